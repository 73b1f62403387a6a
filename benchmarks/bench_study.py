"""Costs of `prs-mocap study` on this machine, and what they mean for a cluster.

    .venv/bin/python benchmarks/bench_study.py warm  [--scene S] [--repeat 3]
    .venv/bin/python benchmarks/bench_study.py dask  [--tasks 200]
    .venv/bin/python benchmarks/bench_study.py scaling [--scene S] [--draws 4] [--samples N]
        [--seed N] [--out DIR]
    .venv/bin/python benchmarks/bench_study.py estimate STUDY [--workers 100]

warm: one render task (the mask capture and two Phase I captures, every camera)
  rendered --repeat times by a fresh renderer process per task (what `prs-mocap
  render` does) and by one warm renderer (blender/render_server.py), alternately
  in this one run; prints the seconds per task of each, the part spent outside
  the images, and the renderer start-up (process start + bpy import) that the
  warm renderer pays once.
dask: the per-task overhead of the Dask scheduler on a LocalCluster of 2 workers
  (wall time of --tasks no-op tasks divided by their number, and one round trip).
scaling: the wall time of a --draws study with 1 worker and with 2 workers
  (separate study folders, one after the other in this run), and the ratio.
estimate: draws per hour on a cluster of --workers one-core workers, from the
  task costs a finished study recorded (STUDY/study.json).

Times on a machine shared with other work are inflated alike for both sides of
a comparison made in one run; ratios are what to read.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import tempfile
import time
from pathlib import Path


def bench_warm(scene: str, repeat: int) -> None:
    from prs_mocap.studies.study import plan_batches, write_draw_scenes
    from prs_mocap.studies.tasks import Batch, WarmRenderer, _cold_render, _IMAGE_LINE, prepare_draw

    tmp = Path(tempfile.mkdtemp(prefix="bench_study_"))
    try:
        ((k, seed, run),) = write_draw_scenes(scene, tmp / "study", 1)
        b = next(x for x in plan_batches(scene, None, 1e9) if x.kind == "manipulator")
        small = Batch("bench", "manipulator", b.captures[:3])
        from dataclasses import asdict

        prep = prepare_draw(str(run), [asdict(small)], None)
        assert prep["ok"], prep
        job = run / "jobs" / "study_bench.json"
        rows = {"cold": [], "warm": []}
        t0 = time.perf_counter()
        warm = WarmRenderer(None, None)
        start = time.perf_counter() - t0
        for _ in range(repeat):
            for mode in ("cold", "warm"):
                shutil.rmtree(run / "renders", ignore_errors=True)
                t = time.perf_counter()
                code, lines = _cold_render(job, None) if mode == "cold" else warm.render(job)
                dt = time.perf_counter() - t
                assert code == 0, lines[-3:]
                img = sum(float(m.group(1)) for m in map(_IMAGE_LINE.match, lines) if m)
                n = sum(1 for ln in lines if _IMAGE_LINE.match(ln))
                rows[mode].append((dt, img, n))
        warm.close()
        print(
            f"render task: {len(small.captures)} captures x cameras = {rows['warm'][0][2]} images, "
            f"{repeat} repeats, alternating"
        )
        for mode, r in rows.items():
            tot = statistics.median(x[0] for x in r)
            img = statistics.median(x[1] for x in r)
            print(
                f"  {mode}: {tot:.2f} s per task, images {img:.2f} s, outside the images "
                f"{tot - img:.2f} s ({100 * (tot - img) / tot:.0f} %)"
            )
        c, w = (statistics.median(x[0] for x in rows[m]) for m in ("cold", "warm"))
        print(
            f"  warm renderer start-up (process + bpy import, paid once per worker): {start:.2f} s "
            f"(bpy import {warm.import_s:.2f} s)"
        )
        print(f"  a warm task saves {c - w:.2f} s = {100 * (c - w) / c:.0f} % of a cold one")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _noop(x):
    return x


def bench_dask(n: int) -> None:
    from distributed import Client

    from prs_mocap.studies.study import local_cluster

    with local_cluster(2) as cluster, Client(cluster) as client:
        client.submit(_noop, -1, pure=False).result()  # warm the workers
        t = time.perf_counter()
        for i in range(20):
            client.submit(_noop, i, pure=False).result()
        rt = (time.perf_counter() - t) / 20
        t = time.perf_counter()
        futs = [client.submit(_noop, i, pure=False) for i in range(n)]
        client.gather(futs)
        per = (time.perf_counter() - t) / n
    print(
        f"dask LocalCluster(2): {1000 * per:.1f} ms per task in a batch of {n}, "
        f"{1000 * rt:.1f} ms per round trip of one task"
    )


def _cpu_s() -> float:
    """User + system CPU seconds of this process and its reaped children."""
    import resource

    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def bench_scaling(scene: str, draws: int, out: Path, samples: int | None, seed: int | None) -> None:
    """Both legs in this one run, 1 worker first; the load average (1 min) before and
    after each leg says how much of the machine other work took meanwhile."""
    import os

    from prs_mocap.studies.study import draw_scene_text, run_study

    out.mkdir(parents=True, exist_ok=True)
    if seed is not None:  # the scene with another base seed (draws that all reach their poses)
        src = out / f"{Path(scene).stem}_seed{seed}.toml"
        src.write_text(draw_scene_text(Path(scene).read_text(), seed, scene))
        scene = str(src)
    walls = {}
    for workers in (1, 2):
        d = out / f"workers-{workers}"
        shutil.rmtree(d, ignore_errors=True)
        load0 = os.getloadavg()[0]
        cpu0 = _cpu_s()
        t = time.perf_counter()
        s = run_study(scene, d, draws, workers=workers, samples=samples, show_progress=False)
        walls[workers] = time.perf_counter() - t
        cpu = _cpu_s() - cpu0  # the workers and their renderers are reaped when the cluster closes
        print(
            f"{draws} draws, {workers} worker(s), samples {samples or 'of the scene'}: "
            f"{walls[workers]:.1f} s wall, {cpu:.1f} CPU-s (= {cpu / walls[workers]:.2f} cores "
            f"on average), {s['counts']}, load average (1 min) {load0:.2f} before, "
            f"{os.getloadavg()[0]:.2f} after",
            flush=True,
        )
        if s["counts"]["ok"] != draws:
            print(
                f"  warning: not every draw finished ({s['failures']}): the legs are not "
                "comparable",
                flush=True,
            )
        estimate(d / "study.json", 100)
    print(f"wall time 1 worker / 2 workers: {walls[1] / walls[2]:.2f}")


def estimate(study_json: Path, workers: int) -> None:
    """Draws per hour on ``workers`` one-core workers from the recorded task costs:
    CPU seconds where the study recorded them (a one-thread task on a free core
    takes about its CPU time; wall times on a busy machine are inflated), else wall."""
    s = json.loads(Path(study_json).read_text())
    ok = [d for d in s["draws"] if d.get("status") == "ok" and d.get("tasks")]
    if not ok:
        print(f"{study_json}: no finished draw with task costs")
        return
    for key, what in (("cpu_s", "CPU"), ("seconds", "wall")):
        if key == "cpu_s" and not all("cpu_s" in t for d in ok for t in d["tasks"]):
            continue
        ana = "analysis_cpu_s" if key == "cpu_s" else "analysis_s"
        prep = [d.get("prepare_s", {}).get(key, 0.0) for d in ok]
        rend = [sum(t[key] for t in d["tasks"]) for d in ok]
        per_draw = [r + d[ana] + p for r, d, p in zip(rend, ok, prep)]
        m = statistics.median(per_draw)
        print(
            f"{study_json}: {len(ok)} draws, {what} seconds per draw (median) {m:.1f} = prepare "
            f"{statistics.median(prep):.1f} + renders {statistics.median(rend):.1f} + analysis "
            f"{statistics.median(d[ana] for d in ok):.1f}; "
            f"{statistics.median(len(d['tasks']) + 2 for d in ok):.0f} tasks per draw"
        )
        print(
            f"  {workers} one-core workers: {workers * 3600 / m:.0f} draws per hour from {what} "
            "time (Dask overhead ~0.003 s per task: negligible; the analysis, one task, sets each "
            "draw's latency)"
        )
    starts = sum(t["start_s"] for d in ok for t in d["tasks"])
    wall = sum(sum(t["seconds"] for t in d["tasks"]) + d["analysis_s"] for d in ok)
    outside = sum(t["seconds"] - t["images_s"] for d in ok for t in d["tasks"])
    n_tasks = sum(len(d["tasks"]) for d in ok)
    n_starts = sum(1 for d in ok for t in d["tasks"] if t["start_s"] > 0)
    print(
        f"  wall time starting renderers (process + bpy import): {starts:.1f} s in {n_starts} "
        f"starts = {100 * starts / wall:.2f} % of all task time; render-task time outside the "
        f"images (job load, scene build, start): {outside / n_tasks:.2f} s per task on average = "
        f"{100 * outside / sum(t['seconds'] for d in ok for t in d['tasks']):.1f} % of {n_tasks} "
        "render tasks"
    )


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = ap.add_subparsers(dest="what", required=True)
    w = sub.add_parser("warm")
    w.add_argument("--scene", default="tests/data/study_tiny.toml")
    w.add_argument("--repeat", type=int, default=3)
    d = sub.add_parser("dask")
    d.add_argument("--tasks", type=int, default=200)
    s = sub.add_parser("scaling")
    s.add_argument("--scene", default="tests/data/study_tiny.toml")
    s.add_argument("--draws", type=int, default=4)
    s.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "bench_study_scaling")
    s.add_argument(
        "--samples", type=int, help="Cycles samples of every render (default: the scene's)"
    )
    s.add_argument(
        "--seed",
        type=int,
        help="base seed in place of the scene's (e.g. one whose draws all reach their poses)",
    )
    e = sub.add_parser("estimate")
    e.add_argument("study", type=Path)
    e.add_argument("--workers", type=int, default=100)
    a = ap.parse_args()
    if a.what == "warm":
        bench_warm(a.scene, a.repeat)
    elif a.what == "dask":
        bench_dask(a.tasks)
    elif a.what == "scaling":
        bench_scaling(a.scene, a.draws, a.out, a.samples, a.seed)
    else:
        p = a.study / "study.json" if a.study.is_dir() else a.study
        estimate(p, a.workers)


if __name__ == "__main__":
    main()
