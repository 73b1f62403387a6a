"""`prs-mocap study SCENE --draws N --out STUDY`: Monte Carlo over tolerance draws on Dask.

Draw k is the scene with its seed replaced by seed + k (STUDY/draw-<k>/scene.toml),
so it draws its own as-built manipulator, cameras, marker gluing, L-frame and
noise, while the designed marker layout and the plan stay the base scene's ([markers]
layout_base_seed and [schedule] validation_base_seed pinned to the base seed: the
draws share one design and one plan, the one `prs-mocap plan` counts the reach of), and
it is a whole `prs-mocap run` in STUDY/draw-<k>/ (render, `prs-mocap analyse`,
evaluate): a later `prs-mocap run` there finds every stage done.  The work is a
dask.distributed graph (studies/tasks.py):

    prepare-<k> ──> render-<k>-<batch> (one per batch of captures) ──> analyse-<k>

on an embedded LocalCluster (``--workers K`` processes, one thread each) or on
the scheduler at ``--scheduler ADDRESS``, whose workers are checked before a
draw is submitted (studies/cluster.py: this package, STUDY's filesystem, one
thread each, a renderer).  A worker killed mid-task loses nothing
that was written: Dask reruns the task elsewhere, and every file is written
atomically by the task that made it.  A rerun submits only what is missing
(draws without result.json, batches with missing images).  At the end,
STUDY/study.json and STUDY/report.html (studies/results.py).
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import time
import zlib
from dataclasses import asdict
from pathlib import Path

from prs_mocap.common.atomic import write_text_atomic
from prs_mocap.common.blas import BLAS_THREADS
from prs_mocap.common.errors import UsageError
from prs_mocap.rig.scene import load_scene
from prs_mocap.rig.scene_edit import edit_scene_text

from prs_mocap.common.io import read_json, tomllib
from prs_mocap.studies.cluster import check_workers, connect, scheduler_guard, wait_for_workers
from prs_mocap.studies.tasks import (
    Batch,
    analyse_draw,
    prepare_draw,
    render_batch,
    renderer_cleanup,
)

# seconds per image at the reference samples, measured on this machine (mini scene):
# only used to cut the renders into tasks of similar length
IMAGE_SECONDS = {"manipulator": (0.8, 32), "wand": (0.05, 8), "lframe": (0.5, 256)}


def draw_scene_text(text: str, seed: int, path: str) -> str:
    """The scene text with its top-level ``seed`` replaced (comments and layout kept)."""
    if type(tomllib.loads(text).get("seed")) is not int:
        raise UsageError(f"{path}: no top-level 'seed = <integer>' line to replace for the draws")
    return edit_scene_text(text, path, {"seed": seed})


def pin_layout_text(text: str, seed: int, path: str) -> str:
    """The scene text with ``[markers] layout_base_seed = seed`` (the marker layout is a
    design quantity: every draw keeps the base scene's), unless the scene sets it."""
    if "layout_base_seed" in tomllib.loads(text).get("markers", {}):
        return text
    key = "markers.layout_base_seed"
    note = "pinned by prs-mocap study: the draws share one layout"
    return edit_scene_text(text, path, {key: seed}, notes={key: note})


def pin_plan_text(text: str, seed: int, path: str) -> str:
    """The scene text with ``[schedule] validation_base_seed = seed`` (the validation poses
    are part of the plan a lab runs on every build, as `prs-mocap plan` counts its reach),
    unless the scene sets it."""
    if "validation_base_seed" in tomllib.loads(text).get("schedule", {}):
        return text
    key = "schedule.validation_base_seed"
    note = "pinned by prs-mocap study: the draws share one plan"
    return edit_scene_text(text, path, {key: seed}, notes={key: note})


def write_draw_scenes(scene_path: str, out: Path, draws: int) -> list[tuple[int, int, Path]]:
    """STUDY/draw-<k>/scene.toml for k < draws; [(k, seed, run dir)].  Refuses a STUDY
    made from another scene (as `prs-mocap run` refuses to mix scenes in one RUN)."""
    text = Path(scene_path).read_text()
    base = load_scene(scene_path)
    out.mkdir(parents=True, exist_ok=True)
    src = out / "scene.toml"
    if src.exists() and src.read_text() != text:
        raise UsageError(f"{out} holds a study of another scene ({src}); use a new --out directory")
    if not src.exists():
        write_text_atomic(src, text)
    rows = []
    for k in range(draws):
        run = out / f"draw-{k}"
        seed = base.seed + k
        pinned = pin_plan_text(pin_layout_text(text, base.seed, scene_path), base.seed, scene_path)
        t = draw_scene_text(pinned, seed, scene_path)
        dest = run / "scene.toml"
        if dest.exists() and dest.read_text() != t:
            raise UsageError(
                f"{dest} differs from draw {k} of {scene_path}; use a new --out directory"
            )
        if not dest.exists():
            run.mkdir(parents=True, exist_ok=True)
            write_text_atomic(dest, t)
        rows.append((k, seed, run))
    return rows


def plan_batches(scene_path: str, samples: int | None, task_seconds: float) -> list[Batch]:
    """The render tasks of one draw: captures of one job kind, every camera, each
    batch about ``task_seconds`` of rendering (IMAGE_SECONDS).  The same for every
    draw: capture ids come from the design, which the draws share."""
    from prs_mocap.lab.calibration_jobs import wand_ids
    from prs_mocap.rig.calibration_objects import LFRAME_CAPTURE
    from prs_mocap.rig.design import MASK_CAPTURE, Design

    scene = load_scene(scene_path)
    n_cams = len(scene.cameras.camera)
    kinds = {
        "manipulator": (
            [MASK_CAPTURE] + [c.id for c in Design.from_scene(scene).captures],
            samples or scene.render.samples,
        ),
        "wand": (wand_ids(scene), samples or scene.wand.samples),
        "lframe": ([LFRAME_CAPTURE], samples or scene.lframe.samples),
    }
    out = []
    for kind, (ids, n_samples) in kinds.items():
        per_image = IMAGE_SECONDS[kind][0] * n_samples / IMAGE_SECONDS[kind][1]
        per_task = max(1, int(task_seconds / (per_image * n_cams)))
        n_tasks = math.ceil(len(ids) / per_task)
        size = math.ceil(len(ids) / n_tasks)  # even batches
        for b in range(n_tasks):
            out.append(Batch(f"{kind}_{b:03d}", kind, tuple(ids[b * size : (b + 1) * size])))
    return [b for b in out if b.captures]


def local_cluster(workers: int, **kw):
    """A LocalCluster of ``workers`` processes, one thread each: one render or
    analysis per core, and a killed worker process is restarted by its nanny.

    The chain's results depend on the BLAS thread count in their last bits (a
    matrix product sums in another order). The workers get `prs-mocap`'s own
    setting (prs_mocap.common.blas: one thread unless this process's environment says
    otherwise), so a draw equals `prs-mocap run` bit for bit.
    """
    import dask
    from distributed import LocalCluster

    env = dict(dask.config.get("distributed.nanny.pre-spawn-environ", {}))
    env.update({k: os.environ.get(k, "1") for k in BLAS_THREADS})
    with dask.config.set({"distributed.nanny.pre-spawn-environ": env}):
        return LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0", **kw
        )


def _client(scheduler: str | None, workers: int):
    from distributed import Client

    if scheduler:
        return connect(scheduler), None
    cluster = local_cluster(workers)
    return Client(cluster), cluster


def _follow(futures: list) -> None:
    """Dask's progress bar on a terminal; one line per finished task otherwise (logs)."""
    from distributed import as_completed, progress

    if sys.stdout.isatty():
        progress(futures, notebook=False)
        print(flush=True)
        return
    for i, f in enumerate(as_completed(futures), start=1):
        print(f"[{i}/{len(futures)}] {f.key.rsplit('-', 1)[0]}: {f.status}", flush=True)


def _submit_draws(
    client,
    out: Path,
    todo: list[tuple[int, int, Path]],
    n_rows: int,
    batches: list[Batch],
    cams: list[str],
    samples: int | None,
    blender: str | None,
    warm: bool,
) -> tuple[dict, list]:
    """The tasks of every draw in ``todo``: ({draw: its analyse future}, every future).
    Workers get absolute paths: their working directory is not the command's."""
    token = f"{zlib.crc32(str(out.resolve()).encode()):08x}"
    finals, futures = {}, []
    for k, seed, run in todo:
        prio = n_rows - k  # earlier draws first: results arrive draw by draw
        path = str(run.resolve())
        prep = client.submit(
            prepare_draw,
            path,
            [asdict(b) for b in batches],
            samples,
            key=f"prepare-{k}-{token}",
            pure=False,
            priority=prio + 2,
        )
        rend = [
            client.submit(
                render_batch,
                prep,
                path,
                asdict(b),
                cams,
                blender,
                warm,
                1,
                key=f"render-{k}-{b.name}-{token}",
                pure=False,
                priority=prio,
            )
            for b in batches
            if not all(p.exists() for p in b.outputs(run, cams))
        ]
        finals[k] = client.submit(
            analyse_draw,
            prep,
            rend,
            path,
            k,
            seed,
            key=f"analyse-{k}-{token}",
            pure=False,
            priority=prio + 1,
        )
        futures += [prep, *rend, finals[k]]
    return finals, futures


def _run_draws(
    client, address: str, out: Path, rows: list, todo: list, job: tuple, show_progress: bool
) -> dict[int, str]:
    """Check the workers, run the draws of ``todo`` (job: the rest of _submit_draws's
    arguments) and wait for them; {draw: error} of those whose tasks raised."""
    from distributed import wait

    with scheduler_guard(client, address, out, rows):
        print(f"dask dashboard: {client.dashboard_link}", flush=True)
        wait_for_workers(client, address)
        blender = job[4]  # (n_rows, batches, cams, samples, blender, warm)
        n = check_workers(client, out, blender, address)
        print(f"study: {n} worker{'s' * (n != 1)} at {address} checked", flush=True)
        client.register_plugin(renderer_cleanup())
        finals, futures = _submit_draws(client, out, todo, *job)
        if show_progress:
            _follow(futures)
        wait(futures)
    errors = {}
    for k, f in finals.items():
        if f.status == "error":
            e = f.exception()
            errors[k] = f"{type(e).__name__}: {e}"
    return errors


def run_study(
    scene_path: str,
    out: Path,
    draws: int,
    *,
    workers: int = 2,
    scheduler: str | None = None,
    spec: dict | None = None,
    samples: int | None = None,
    blender: str | None = None,
    warm: bool = True,
    task_seconds: float = 30.0,
    retry_failed: bool = False,
    show_progress: bool = True,
    client=None,
) -> dict:
    """Run (or finish) the study; returns the contents of STUDY/study.json.

    spec: accuracy a build must reach after calibration to count in the yield,
    {"position_mm": ..., "orientation_deg": ...} (validation RMS; either may be None).
    client: an existing distributed.Client (tests); otherwise one is made here.
    """
    from prs_mocap.studies import results as study_report

    out = Path(out)
    if draws < 1:
        raise UsageError(f"--draws must be >= 1, got {draws}")
    rows = write_draw_scenes(scene_path, out, draws)
    cams = [c.name for c in load_scene(scene_path).cameras.camera]
    batches = plan_batches(scene_path, samples, task_seconds)
    config = {
        "scene": str(scene_path),
        "draws": draws,
        "spec": spec,
        "samples": samples,
        "blender": blender,
        "warm": warm,
        "task_seconds": task_seconds,
        "batches": len(batches),
    }

    def done(run: Path) -> bool:
        f = run / "result.json"
        return f.exists() and not (retry_failed and read_json(f).get("status") == "failed")

    todo = [(k, seed, run) for k, seed, run in rows if not done(run)]
    print(
        f"study: {draws} draws of {scene_path}, {len(rows) - len(todo)} done already, "
        f"{len(todo)} to run, {len(batches)} render tasks per draw",
        flush=True,
    )
    errors: dict[int, str] = {}
    t0 = time.monotonic()
    if todo:
        own = client is None
        cluster = None
        if own:
            client, cluster = _client(scheduler, workers)
        address = scheduler or client.scheduler.address
        try:
            job = (len(rows), batches, cams, samples, blender, warm)
            errors = _run_draws(client, address, out, rows, todo, job, show_progress)
        finally:
            if own:
                client.close()
                if cluster is not None:
                    cluster.close()
    summary = study_report.write_study(
        out, rows, errors, config, spec, wall_s=time.monotonic() - t0
    )
    return summary


def parse_spec(text: str | None) -> dict | None:
    """'0.03mm,0.01deg' -> {"position_mm": 0.03, "orientation_deg": 0.01}."""
    if not text:
        return None
    spec: dict = {"position_mm": None, "orientation_deg": None}
    for part in (p.strip() for p in text.split(",") if p.strip()):
        m = re.fullmatch(r"([0-9.]+(?:e-?\d+)?)\s*(mm|deg)", part)
        if not m:
            raise UsageError(f"--spec: expected e.g. '0.05mm' or '0.05mm,0.02deg', got '{part}'")
        spec["position_mm" if m.group(2) == "mm" else "orientation_deg"] = float(m.group(1))
    return spec


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("study", help="Monte Carlo over SCENE's tolerance draws on dask.distributed")
    p.add_argument("scene")
    p.add_argument(
        "--draws", type=int, required=True, help="number of draws (draw k uses seed + k)"
    )
    p.add_argument("--out", required=True, type=Path, help="study directory")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--workers", type=int, default=2, help="LocalCluster worker processes (default 2)"
    )
    g.add_argument("--scheduler", help="address of a running dask scheduler, e.g. tcp://host:8786")
    p.add_argument(
        "--spec",
        help="accuracy for the yield: validation RMS after calibration, "
        "e.g. '0.03mm,0.01deg' (default 0.05mm,0.02deg)",
        default="0.05mm,0.02deg",
    )
    p.add_argument(
        "--samples", type=int, help="Cycles samples of every render (default: the scene's)"
    )
    p.add_argument("--blender", help="render with this Blender binary instead of the bpy module")
    p.add_argument(
        "--cold", action="store_true", help="a fresh renderer process per task (no warm bpy)"
    )
    p.add_argument(
        "--task-seconds", type=float, default=30.0, help="aimed render time of one task (s)"
    )
    p.add_argument(
        "--retry-failed", action="store_true", help="run the draws recorded as failed again"
    )

    def _run(a: argparse.Namespace) -> int:
        if a.workers < 1:
            raise UsageError(f"--workers must be >= 1, got {a.workers}")
        s = run_study(
            a.scene,
            a.out,
            a.draws,
            workers=a.workers,
            scheduler=a.scheduler,
            spec=parse_spec(a.spec),
            samples=a.samples,
            blender=a.blender,
            warm=not a.cold,
            task_seconds=a.task_seconds,
            retry_failed=a.retry_failed,
            show_progress=True,
        )
        from prs_mocap.studies.results import format_headline

        print(format_headline(s))
        print(f"study: {a.out / 'study.json'}, report: {a.out / 'report.html'}")
        return 1 if s["counts"].get("error") else 0

    p.set_defaults(func=_run)
