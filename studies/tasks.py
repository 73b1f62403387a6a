"""Worker-side tasks of `prs-mocap study` (they run inside Dask workers).

One draw is one run directory STUDY/draw-<k>/ (the contract of docs/architecture.md), made
by three kinds of task:

- ``prepare_draw``: solve the draw's as-built poses (rig/), write RUN/truth and
  one render job per batch (RUN/jobs/study_<batch>.json).  Cheap; an
  unreachable pose fails the draw here.
- ``render_batch``: render one batch of captures with every camera, in a warm
  renderer (blender/render_server.py) that the worker process keeps across tasks.
  Images already on disk are skipped; each image is written atomically by
  the renderer that made it (render_job.py).
- ``analyse_draw``: `prs-mocap analyse RUN` (it reads only RUN/renders,
  design.toml, plan.json) and the evaluation against RUN/truth, with the stage
  marks and timings `prs-mocap run` leaves, then RUN/result.json (atomic).

A draw that fails for a reason of its own (an unreachable pose, a singular
build, a calibration that does not converge) is not an exception here: the
task returns, and RUN/result.json records, {"status": "failed", "stage", "reason"},
so the study goes on.  Anything else (a renderer crash, a bug) raises, is
reported by the study as an error, and is retried by the next rerun.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import re
import subprocess
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prs_mocap.lab.render import BLENDER_DIR
from prs_mocap.rig.kinematics import UnreachablePose
from prs_mocap.rig.scene import SceneError

from prs_mocap.common.atomic import write_text_atomic
from prs_mocap.common.errors import ClusterError
from prs_mocap.common.io import read_json, write_json
from prs_mocap.lab.render import render_command

RENDER_SERVER = BLENDER_DIR / "render_server.py"
# what makes one draw fail on its own (its build, its poses, its data), not the study
DRAW_ERRORS = (
    UnreachablePose,
    SceneError,
    ValueError,
    RuntimeError,
    ArithmeticError,
    np.linalg.LinAlgError,
    FileNotFoundError,
)
RENDER_STAGES = ("render manipulator", "render wand and L-frame")  # as stage_run._render_stages
_IMAGE_LINE = re.compile(r"^\[\d+/\d+\] \S+ (\d+\.\d+) s")


@dataclass(frozen=True)
class Batch:
    """One render task: some captures of one job kind, every camera."""

    name: str  # job file RUN/jobs/study_<name>.json
    kind: str  # "manipulator" | "wand" | "lframe"
    captures: tuple[str, ...]

    def outputs(self, run: Path, cameras: list[str]) -> list[Path]:
        return [run / "renders" / c / f"{cam}.exr" for c in self.captures for cam in cameras]


def stage_mark(run: Path, name: str) -> Path:
    """The file `prs-mocap run` leaves when stage ``name`` is done (stage_run.run_all)."""
    return run / ".stages" / name.replace(" ", "_").replace("(", "").replace(")", "")


def failed(stage: str, e: BaseException) -> dict:
    return {"status": "failed", "stage": stage, "reason": f"{type(e).__name__}: {e}"}


def require_study(run: Path) -> None:
    """A worker that does not see STUDY (another filesystem, a worker that joined after
    the start-up checks) must not record the draw as failed, which a rerun would keep:
    a ClusterError is an error of the study, and the next rerun runs the draw again."""
    if not (run / "scene.toml").exists():
        try:
            from distributed import get_worker

            who = f"worker {get_worker().address}"
        except ValueError:  # not in a Dask worker
            who = "this process"
        raise ClusterError(
            f"{who} does not see {run / 'scene.toml'}: put STUDY on a filesystem every "
            "worker mounts at the same path"
        )


# ------------------------------------------------------------------ prepare


def prepare_draw(run: str, batches: list[dict], samples: int | None) -> dict:
    """Truth and the render jobs of one draw; {"ok": True} or a failure record."""
    from prs_mocap.lab.calibration_jobs import lframe_job, wand_job, write_calibration_truth
    from prs_mocap.lab.jobs import Lab, render_job
    from prs_mocap.stages.render import prepare_run
    from prs_mocap.lab.truth_export import write_truth
    from prs_mocap.rig.calibration_objects import wand_wave

    t0, c0 = time.perf_counter(), time.process_time()
    run_p = Path(run)
    require_study(run_p)
    try:
        scene = prepare_run(str(run_p / "scene.toml"), run_p)
        lab = Lab.from_scene(scene)
        ids = [c.id for c in lab.all_captures()]
        cams = [c.name for c in scene.cameras.camera]
        # the files and the order `prs-mocap render` + `render-calibration` write them in
        write_truth(lab, run_p, ids, cams)
        manip = render_job(lab, run_p, ids, cams, samples or scene.render.samples, blend_file=None)
        manip["write_truth"] = False
        wave = wand_wave(scene, None)
        write_calibration_truth(scene, run_p, wave)
        jobs = {
            "manipulator": manip,
            "wand": wand_job(scene, run_p, wave, samples or scene.wand.samples),
            "lframe": lframe_job(scene, run_p, samples or scene.lframe.samples),
        }
    except DRAW_ERRORS as e:
        return {"ok": False, **failed("prepare", e)}
    for b in map(lambda d: Batch(**d), batches):
        job = dict(jobs[b.kind])
        want = set(b.captures)
        job["captures"] = [c for c in job["captures"] if c["id"] in want]
        if len(job["captures"]) != len(want):
            raise ValueError(f"{run}: batch {b.name} names captures the draw does not have")
        write_json(run_p / "jobs" / f"study_{b.name}.json", job)
    return {"ok": True, "seconds": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}


# ------------------------------------------------------------------ render


class WarmRenderer:
    """blender/render_server.py in a child process: bpy imported once, jobs one by one."""

    def __init__(self, blender: str | None = None, threads: int | None = None):
        extra = [str(threads)] if threads else []
        cmd = render_command(None, blender, RENDER_SERVER, extra, threads)
        t0 = time.perf_counter()
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            cmd,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            env=env,
        )
        line = self._read_until("render_server: ready")
        self.import_s = float(line.split()[-1])
        self.start_s = time.perf_counter() - t0  # process start + bpy import
        self.jobs = 0

    def _read_until(self, prefix: str, lines: list[str] | None = None) -> str:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            if line.startswith(prefix):
                return line
            if lines is not None:
                lines.append(line)
        raise RuntimeError(
            f"renderer {self.proc.args[0]} exited (code {self.proc.wait()}) "
            f"before '{prefix}': {(lines or [''])[-1]}"
        )

    def alive(self) -> bool:
        return self.proc.poll() is None

    def cpu_s(self) -> float:
        """CPU seconds the renderer process has used so far (all its render threads)."""
        import psutil

        t = psutil.Process(self.proc.pid).cpu_times()
        return t.user + t.system

    def render(self, job_path: Path) -> tuple[int, list[str]]:
        assert self.proc.stdin is not None
        lines: list[str] = []
        self.proc.stdin.write(f"{Path(job_path).resolve()}\n")
        self.proc.stdin.flush()
        code = int(self._read_until("render_server: done", lines).split()[2])
        self.jobs += 1
        return code, lines

    def close(self) -> None:
        if self.alive():
            try:
                assert self.proc.stdin is not None
                self.proc.stdin.write("\n")
                self.proc.stdin.close()
                self.proc.wait(timeout=30)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()


_RENDERERS: dict[tuple, WarmRenderer] = {}  # this worker process's warm renderers
_LOCK = threading.Lock()


@atexit.register
def _close_renderers() -> None:
    for r in _RENDERERS.values():
        r.close()
    _RENDERERS.clear()


def renderer_cleanup():
    """A Dask worker plugin that stops this worker's warm renderers when the worker closes."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class RendererCleanup(WorkerPlugin):
        name = "prs-mocap-renderers"
        idempotent = True  # a second study on the same cluster must not stop the renderers

        def teardown(self, worker):
            _close_renderers()

    return RendererCleanup()


def warm_renderer(blender: str | None, threads: int | None) -> tuple[WarmRenderer, bool]:
    """This process's renderer for (blender, threads), started if needed;
    (renderer, started now)."""
    key = (blender, threads)
    r = _RENDERERS.get(key)
    if r is not None and r.alive():
        return r, False
    r = _RENDERERS[key] = WarmRenderer(blender, threads)
    return r, True


def _children_cpu_s() -> float:
    """CPU seconds of this process's finished (waited-for) child processes."""
    import resource

    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _cold_render(job_path: Path, blender: str | None) -> tuple[int, list[str]]:
    """One fresh renderer process per job (what `prs-mocap render` does)."""
    from prs_mocap.lab.render import run_job

    lines: list[str] = []
    try:
        run_job(job_path, blender, on_line=lines.append)
    except RuntimeError as e:
        return 1, [*lines, str(e)]
    return 0, lines


@contextlib.contextmanager
def serial_analysis():
    """One process per task: the analysis's own per-image pools stay in this process
    (a Dask worker is one core; its results do not depend on the process, workers.py),
    and OpenCV runs on this thread alone (its pool has a thread per core of the node,
    which only compete with the other workers; its results do not depend on it,
    tests/test_reconstruction_blobs.py)."""
    import cv2

    from prs_mocap.common import workers

    saved, saved_cv = workers.MAX_WORKERS, cv2.getNumThreads()
    workers.MAX_WORKERS = 1
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        workers.MAX_WORKERS = saved
        cv2.setNumThreads(saved_cv)


def render_batch(
    prep: dict,
    run: str,
    batch: dict,
    cameras: list[str],
    blender: str | None = None,
    warm: bool = True,
    threads: int | None = 1,
) -> dict:
    """Render one batch of a prepared draw; timing figures of the task (s).

    seconds: the whole task; images_s: the sum of the per-image render times the
    renderer logs; start_s: starting the warm renderer (process start, bpy
    import) when this task had to, else 0; setup_s = seconds - images_s -
    start_s: job load and scene build, and for a cold renderer (warm False)
    also its process start and bpy import.  cpu_s: CPU seconds the renderer
    spent on this task (start-up included), which a busy machine does not inflate
    as it does the wall times.
    """
    b = Batch(**{**batch, "captures": tuple(batch["captures"])})
    out = {
        "batch": b.name,
        "kind": b.kind,
        "images": 0,
        "seconds": 0.0,
        "images_s": 0.0,
        "start_s": 0.0,
        "setup_s": 0.0,
        "warm": warm,
        "pid": os.getpid(),
    }
    if not prep.get("ok"):
        return {**out, "skipped": "draw failed"}
    run_p = Path(run)
    require_study(run_p)
    todo = [p for p in b.outputs(run_p, cameras) if not p.exists()]
    if not todo:
        return out
    job_path = run_p / "jobs" / f"study_{b.name}.json"
    t0 = time.perf_counter()
    with _LOCK:
        if warm:
            r, started = warm_renderer(blender, threads)
            start_s = r.start_s if started else 0.0
            c0 = 0.0 if started else r.cpu_s()
            code, lines = r.render(job_path)
            cpu_s = r.cpu_s() - c0
        else:
            c0 = _children_cpu_s()
            code, lines = _cold_render(job_path, blender)
            start_s, cpu_s = 0.0, _children_cpu_s() - c0
    seconds = time.perf_counter() - t0
    if code != 0:
        err = next(
            (ln for ln in reversed(lines) if "error" in ln.lower()), lines[-1] if lines else ""
        )
        raise RuntimeError(f"render job {job_path} failed (exit {code}): {err}")
    images_s = sum(float(m.group(1)) for m in map(_IMAGE_LINE.match, lines) if m)
    n = sum(1 for ln in lines if _IMAGE_LINE.match(ln))
    return {
        **out,
        "images": n,
        "seconds": seconds,
        "images_s": images_s,
        "start_s": start_s,
        "setup_s": seconds - images_s - start_s,
        "cpu_s": cpu_s,
    }


# ------------------------------------------------------------------ analyse


def analyse_draw(prep: dict, renders: list[dict], run: str, draw: int, seed: int) -> dict:
    """Every analysis stage of one draw, then its summary in RUN/result.json."""
    from prs_mocap.studies import results as study_report
    from prs_mocap.stages.run import _analysis_stages, analyse

    run_p = Path(run)
    require_study(run_p)
    t0, c0 = time.perf_counter(), time.process_time() + _children_cpu_s()
    head = {"draw": draw, "seed": seed, "pid": os.getpid()}
    if not prep.get("ok"):
        result = {**head, **{k: prep[k] for k in ("status", "stage", "reason")}}
        write_json(run_p / "result.json", result)
        return result
    # the render stages are done: tell `prs-mocap run`, with the renderers' time
    timings_path = run_p / "results" / "timings.json"
    timings = read_json(timings_path) if timings_path.exists() else {}
    for name, kinds in zip(RENDER_STAGES, (("manipulator",), ("wand", "lframe"))):
        spent = sum(r["seconds"] for r in renders if r["kind"] in kinds)
        if spent or name not in timings:
            timings[name] = round(timings.get(name, 0.0) + spent, 2)
        write_text_atomic(stage_mark(run_p, name), "done\n")  # as `prs-mocap run` marks a stage
    write_json(timings_path, timings)
    log = run_p / "analysis.log"
    with (
        open(log, "a") as f,
        contextlib.redirect_stdout(f),
        contextlib.redirect_stderr(f),
        serial_analysis(),
    ):
        try:
            analyse(run_p)
            status = None
        except DRAW_ERRORS as e:
            traceback.print_exc(file=f)
            stage = next(
                (n for n, _ in _analysis_stages(run_p) if not stage_mark(run_p, n).exists()), "?"
            )
            status = failed(stage, e)
    if status is not None:
        result = {**head, **status}
    else:
        result = {**head, "status": "ok", **study_report.summarise_draw(run_p)}
    result["analysis_s"] = round(time.perf_counter() - t0, 2)
    result["analysis_cpu_s"] = round(time.process_time() + _children_cpu_s() - c0, 2)
    result["prepare_s"] = {k: round(prep[k], 2) for k in ("seconds", "cpu_s") if k in prep}
    result["tasks"] = [{k: v for k, v in r.items() if k != "pid"} for r in renders]
    write_json(run_p / "result.json", result)
    return result
