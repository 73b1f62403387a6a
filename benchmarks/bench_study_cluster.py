"""`prs-mocap study --scheduler` on real Dask processes: throughput and the scheduler's cost.

    .venv/bin/python -m benchmarks.bench_study_cluster scaling [--workers 1 2 4] [--draws 4]
        [--seed N] [--out DIR]
    .venv/bin/python -m benchmarks.bench_study_cluster overhead [--tasks 200]

(from the repository root: the Dask processes come from tests/helpers.py)

scaling: for each worker count, a `dask scheduler` and that many `dask worker ADDRESS
  --nthreads 1` processes on 127.0.0.1 (started as a user starts them), then the
  `prs-mocap study SCENE --draws N --scheduler ADDRESS` command; prints its wall time,
  draws per hour, the CPU seconds of the workers and their renderers, and the load
  average before and after.  More workers than cores oversubscribe the machine.
overhead: one worker; the round trip of an empty task through the scheduler against
  the same call in this process, a batch of --tasks empty tasks, and Dask's own record
  of them (the task stream: time on the worker against time from submission).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tests.helpers import ROOT, DaskProcesses


def _tree_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a live process, its live descendants and their
    reaped children."""
    import psutil

    total = 0.0
    try:
        root = psutil.Process(pid)
        for p in [root, *root.children(recursive=True)]:
            t = p.cpu_times()
            total += t.user + t.system + t.children_user + t.children_system
    except psutil.NoSuchProcess:
        pass
    return total


def _connected(address: str, n: int, timeout: float = 600) -> None:
    from distributed import Client

    with Client(address, timeout=60) as c:
        c.wait_for_workers(n, timeout=timeout)


def bench_scaling(scene: str, workers: list[int], draws: int, out: Path, seed: int | None) -> None:
    from prs_mocap.studies.study import draw_scene_text

    out.mkdir(parents=True, exist_ok=True)
    if seed is not None:  # the scene with another base seed (draws that all reach their poses)
        src = out / f"{Path(scene).stem}_seed{seed}.toml"
        src.write_text(draw_scene_text(Path(scene).read_text(), seed, scene))
        scene = str(src)
    for n in workers:
        study = out / f"workers-{n}"
        shutil.rmtree(study, ignore_errors=True)
        with DaskProcesses(out / f"logs-{n}") as dp:
            address = dp.scheduler()
            for i in range(n):
                dp.worker(address, f"w{i}")
            _connected(address, n)
            load0 = os.getloadavg()[0]
            t = time.perf_counter()
            p = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "prs_mocap.cli",
                    "study",
                    scene,
                    "--draws",
                    str(draws),
                    "--out",
                    str(study),
                    "--scheduler",
                    address,
                ],
                cwd=ROOT,
                capture_output=True,
                text=True,
            )
            wall = time.perf_counter() - t
            cpu = sum(_tree_cpu_s(pr.pid) for name, pr in dp.procs.items() if name != "scheduler")
            sched = _tree_cpu_s(dp.procs["scheduler"].pid)
        ok = "draws: %d ok" % draws in p.stdout
        print(
            f"{n} worker(s), {draws} draws: {wall:.1f} s wall = {draws * 3600 / wall:.0f} draws "
            f"per hour; workers and renderers {cpu:.0f} CPU-s ({cpu / draws:.1f} per draw, "
            f"{cpu / wall:.2f} cores busy on average), scheduler {sched:.1f} CPU-s; load average "
            f"(1 min) {load0:.1f} before, {os.getloadavg()[0]:.1f} after"
            + (
                ""
                if ok
                else f"; NOT all ok (exit {p.returncode}): {p.stdout[-300:]}{p.stderr[-300:]}"
            ),
            flush=True,
        )


def _noop(x):
    return x


def bench_overhead(n: int) -> None:
    from distributed import Client, get_task_stream

    with DaskProcesses(Path(tempfile.mkdtemp(prefix="bench_cluster_"))) as dp:
        address = dp.scheduler()
        dp.worker(address, "w0")
        _connected(address, 1)
        with Client(address, timeout=60) as client:
            client.submit(_noop, -1, pure=False).result()  # the worker has the function
            trips = []
            for i in range(50):
                t = time.perf_counter()
                client.submit(_noop, i, pure=False).result()
                trips.append(time.perf_counter() - t)
            t = time.perf_counter()
            for i in range(50):
                _noop(i)
            local = (time.perf_counter() - t) / 50
            with get_task_stream(client=client) as ts:
                t = time.perf_counter()
                client.gather([client.submit(_noop, i, pure=False) for i in range(n)])
                batch = (time.perf_counter() - t) / n
        compute = [
            sum(s["stop"] - s["start"] for s in r["startstops"] if s["action"] == "compute")
            for r in ts.data
        ]
    print(
        f"empty task through the scheduler at {address} (1 worker, separate processes): round trip "
        f"median {1000 * statistics.median(trips):.1f} ms (min {1000 * min(trips):.1f}, of 50); "
        f"the same call in this process {1e6 * local:.2f} us"
    )
    print(
        f"  batch of {n}: {1000 * batch:.2f} ms per task; the task stream's compute time per task "
        f"median {1e6 * statistics.median(compute):.0f} us (of {len(compute)} recorded)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = ap.add_subparsers(dest="what", required=True)
    s = sub.add_parser("scaling")
    s.add_argument("--scene", default=str(ROOT / "tests" / "data" / "study_tiny.toml"))
    s.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4])
    s.add_argument("--draws", type=int, default=4)
    s.add_argument("--seed", type=int, help="base seed in place of the scene's")
    s.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "bench_study_cluster")
    o = sub.add_parser("overhead")
    o.add_argument("--tasks", type=int, default=200)
    a = ap.parse_args()
    if a.what == "scaling":
        bench_scaling(a.scene, a.workers, a.draws, a.out, a.seed)
    else:
        bench_overhead(a.tasks)


if __name__ == "__main__":
    main()
