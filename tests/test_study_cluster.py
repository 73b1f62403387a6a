"""`prs-mocap study --scheduler` against real Dask processes: `dask scheduler` and
`dask worker ADDRESS --nthreads 1` on 127.0.0.1, started as a user starts them
(tests.helpers.DaskProcesses), on tests/data/study_tiny.toml.

- a 2-draw study through the scheduler gives the LocalCluster study's results;
- a worker killed mid-render (its whole process group, the renderer too) and a
  worker joining while the study runs: the lost task runs again elsewhere, the
  images it had finished are kept, and the results are the same;
- the scheduler killed mid-study: one line naming it, exit 2; a rerun on another
  scheduler finishes the study and leaves the finished draw alone;
- unfit workers (two threads, no prs_mocap, another filesystem at STUDY, no
  Blender) are named, one line per problem, before anything is submitted.

One cluster (a scheduler and two workers) serves the tests; the lost scheduler and
the unfit workers have a scheduler of their own.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import threading
import time
from pathlib import Path

import pytest

from tests.helpers import ROOT, DaskProcesses, free_port

pytestmark = pytest.mark.render

SCENE = str(ROOT / "tests" / "data" / "study_tiny.toml")
# what depends on where and when a study ran, not on its results
COSTS = {"wall_s_this_invocation", "task_costs"}
DRAW_COSTS = {"pid", "timings_s", "analysis_s", "analysis_cpu_s", "prepare_s", "tasks"}
# the files of a draw that hold its results (bytes compared)
DRAW_FILES = ("renders/*/*.exr", "reconstruction/*.json", "cameras/*.json", "truth/*.json",
              "results/parameters_*.json", "results/evaluation.json")
ERROR = "prs-mocap study: error: "


def study_results(study: Path) -> dict:
    """STUDY/study.json without its costs and timings (and the scene's spelling)."""
    s = json.loads((study / "study.json").read_text())
    s = {k: v for k, v in s.items() if k not in COSTS}
    s["config"] = {k: v for k, v in s["config"].items() if k != "scene"}
    s["draws"] = [{k: v for k, v in d.items() if k not in DRAW_COSTS} for d in s["draws"]]
    return s


def assert_same_draw(a: Path, b: Path) -> None:
    files = sorted(str(p.relative_to(a)) for g in DRAW_FILES for p in a.glob(g))
    assert len(files) > 100 and files == sorted(str(p.relative_to(b)) for g in DRAW_FILES
                                                for p in b.glob(g))
    for f in files:
        assert (a / f).read_bytes() == (b / f).read_bytes(), f"{a / f} != {b / f}"


def study_cli(*args: str, cwd: Path = ROOT, env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "prs_mocap.cli", "study", SCENE, *args], cwd=cwd,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(p: subprocess.Popen, timeout: float = 3000) -> tuple[int, str, str]:
    try:
        out, err = p.communicate(timeout=timeout)
    finally:
        if p.poll() is None:
            p.kill()
    return p.returncode, out, err


def error_lines(stderr: str) -> list[str]:
    """The command's own error lines (Dask may log other lines on stderr)."""
    lines = stderr.splitlines()
    first = next((i for i, ln in enumerate(lines) if ln.startswith(ERROR)), None)
    assert first is not None, stderr[-3000:]
    return [lines[first][len(ERROR):], *(ln for ln in lines[first + 1:] if ln.startswith("worker"))]


def workers_by_name(address: str) -> dict[str, str]:
    from distributed import Client

    with Client(address, timeout=60) as c:
        return c.run_on_scheduler(lambda dask_scheduler: {
            ws.name: a for a, ws in dask_scheduler.workers.items()})


def wait_workers(address: str, names: set[str], timeout: float = 600) -> dict[str, str]:
    """{name: address} once exactly the workers ``names`` are connected."""
    deadline = time.monotonic() + timeout
    while (seen := workers_by_name(address)).keys() != names:
        assert time.monotonic() < deadline, f"workers {sorted(seen)}, expected {sorted(names)}"
        time.sleep(0.5)
    return seen


def wait_for(what: str, cond, alive, deadline_s: float = 1200):
    """cond()'s first true value, polled while alive() (the study runs)."""
    deadline = time.monotonic() + deadline_s
    while not (got := cond()):
        assert alive(), f"the study ended before {what}"
        assert time.monotonic() < deadline, f"no {what} after {deadline_s} s"
        time.sleep(0.1)
    return got


@pytest.fixture(scope="module")
def dask_procs(tmp_path_factory):
    with DaskProcesses(tmp_path_factory.mktemp("dask")) as dp:
        yield dp


@pytest.fixture(scope="module")
def cluster(dask_procs) -> str:
    """The scheduler's address; its workers w1 and w2 (the tests may replace them)."""
    address = dask_procs.scheduler()
    for name in ("w1", "w2"):
        dask_procs.worker(address, name)
    wait_workers(address, {"w1", "w2"})
    return address


@pytest.fixture
def local_study(tiny_study) -> Path:
    """The reference: the same 2-draw study on the embedded LocalCluster (2 workers),
    `prs-mocap study SCENE --draws 2` (tests/conftest.py tiny_study; read only)."""
    return tiny_study


def test_study_through_a_scheduler_equals_the_local_cluster(cluster, local_study, tmp_path):
    # --out relative to a folder that is neither the workers' nor the repository's: the
    # workers must get absolute paths
    code, out, err = finish(study_cli("--draws", "2", "--out", "study", "--scheduler", cluster,
                                      cwd=tmp_path))
    assert code == 0, out[-2000:] + err[-2000:]
    assert f"study: 2 workers at {cluster} checked" in out
    assert "dask dashboard: http://127.0.0.1:" in out and "draws: 2 ok, 0 failed, 0 errors" in out
    study = tmp_path / "study"
    assert study_results(study)["counts"] == {"ok": 2, "failed": 0, "error": 0}
    assert study_results(study) == study_results(local_study)
    for k in range(2):
        assert_same_draw(local_study / f"draw-{k}", study / f"draw-{k}")


def test_killed_worker_and_a_worker_joining_late(cluster, dask_procs, local_study, tmp_path):
    """The worker rendering the wand is killed with its renderer once some of the wand's
    images are written (the manipulator render keeps the other worker busy), and a new
    worker joins: the lost task runs there or on the survivor, rendering only what is
    missing; stale temporary files are gone and the draw equals the reference."""
    from distributed import Client, get_task_stream

    from prs_mocap.studies.study import run_study

    out = tmp_path / "killed"
    renders = out / "draw-0" / "renders"
    names = workers_by_name(cluster)
    box: dict = {}
    with Client(cluster, timeout=60) as client, get_task_stream(client=client) as stream:
        th = threading.Thread(target=lambda: box.setdefault(
            "s", run_study(SCENE, out, 1, client=client, show_progress=False)))
        th.start()

        def wand_in_hand():
            done = sorted(renders.glob("wand.*/*.exr"))
            holders = [a for a, keys in client.processing().items()
                       if any(k.startswith("render-0-wand") for k in keys)]
            return (holders[0], done) if holders and done else None

        victim, before = wait_for("a wand render with images written", wand_in_hand, th.is_alive)
        mtimes = {p: p.stat().st_mtime_ns for p in before}
        dask_procs.kill(next(n for n, a in names.items() if a == victim))
        late = "late"
        dask_procs.worker(cluster, late)
        th.join(timeout=3000)
        assert not th.is_alive()
    s = box["s"]
    assert s["counts"] == {"ok": 1, "failed": 0, "error": 0}, s["failures"]
    ran = [(t["key"], t["worker"]) for t in stream.data]
    (wand_key,) = {k for k, _ in ran if k.startswith("render-0-wand")}
    # held by the victim when it died, run again and finished on another worker
    wand_ran_on = [w for k, w in ran if k == wand_key]
    assert wand_ran_on and victim not in wand_ran_on
    now = workers_by_name(cluster)
    assert now[late] in {w for _, w in ran}, "the late worker took no task"
    # the images written before the kill were kept, not rendered again
    assert all(p.stat().st_mtime_ns == m for p, m in mtimes.items())
    (task,) = [t for t in s["draws"][0]["tasks"] if t["kind"] == "wand"]
    n_wand = len(list(renders.glob("wand.*/*.exr")))
    assert task["images"] <= n_wand - len(before)
    assert not list(renders.glob("*/.*")), "temporary files left in the renders"
    assert_same_draw(local_study / "draw-0", out / "draw-0")
    assert study_results(out)["draws"][0] == study_results(local_study)["draws"][0]
    wait_workers(cluster, set(now))


def test_lost_scheduler_then_resume(cluster, dask_procs, local_study, tmp_path):
    """A scheduler killed while draw 1 renders (draw 0 finished, as if an earlier
    invocation had made it): one line and exit 2; the rerun on another scheduler runs
    only draw 1, keeps its images and gives the reference's results."""
    study = tmp_path / "study"
    shutil.copytree(local_study / "draw-0", study / "draw-0")
    kept = study / "draw-0" / "result.json"
    kept_bytes, kept_mtime = kept.read_bytes(), kept.stat().st_mtime_ns
    lost = dask_procs.scheduler("lost-scheduler")
    dask_procs.worker(lost, "lost-worker")
    p = study_cli("--draws", "2", "--out", str(study), "--scheduler", lost)
    wait_for("an image of draw 1", lambda: any(study.glob("draw-1/renders/*/*.exr")),
             lambda: p.poll() is None)
    dask_procs.kill("lost-scheduler")
    code, out, err = finish(p, timeout=300)
    dask_procs.kill("lost-worker")  # the rest of that cluster
    assert code == 2, out[-2000:] + err[-2000:]
    assert error_lines(err) == [
        f"lost the Dask scheduler {lost}: 1 of 2 draws finished, kept in {study}; rerun the "
        "same command with a running scheduler to resume"
    ]
    assert not (study / "study.json").exists()
    images = {p: p.stat().st_mtime_ns for p in study.glob("draw-1/renders/*/*.exr")}
    code, out, err = finish(study_cli("--draws", "2", "--out", str(study), "--scheduler", cluster))
    assert code == 0, out[-2000:] + err[-2000:]
    assert "1 done already, 1 to run" in out
    assert kept.read_bytes() == kept_bytes and kept.stat().st_mtime_ns == kept_mtime
    assert images and all(p.stat().st_mtime_ns == m for p, m in images.items())
    assert not list(study.glob("draw-1/renders/*/.*")), "temporary files left in the renders"
    assert study_results(study) == study_results(local_study)
    assert_same_draw(local_study / "draw-1", study / "draw-1")


def plain_python(venv: Path) -> str:
    """A Python with this environment's Dask but not prs_mocap: a venv whose one .pth
    adds this environment's site-packages as a plain folder, so the .pth files there
    (the editable install's finder among them) are not run."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = str(venv / "bin" / "python")
    site = subprocess.run([python, "-c", "import site; print(site.getsitepackages()[0])"],
                          check=True, capture_output=True, text=True).stdout.strip()
    Path(site, "main-environment.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    probe = subprocess.run([python, "-c", "import distributed, prs_mocap"], capture_output=True,
                           text=True, cwd=venv)
    assert "No module named 'prs_mocap'" in probe.stderr, probe.stderr
    return python


def test_unfit_workers_are_named_before_anything_runs(dask_procs, tmp_path):
    """A scheduler of its own (no study has run there: a worker without the package could
    not even start where a study has registered its worker plugin) with a fit worker and
    two unfit ones: each unfit one is named with its problem, and no draw is started."""
    address = dask_procs.scheduler("unfit-scheduler")
    dask_procs.worker(address, "fit")
    dask_procs.worker(address, "two-threads", nthreads=2)
    dask_procs.worker(address, "no-package", python=plain_python(tmp_path / "venv"))
    try:
        names = wait_workers(address, {"fit", "two-threads", "no-package"})
        study = tmp_path / "study"
        code, out, err = finish(study_cli("--draws", "1", "--out", str(study), "--scheduler",
                                          address))
        assert code == 2, out[-2000:] + err[-2000:]
        assert sorted(error_lines(err)) == sorted([
            f"worker {names['no-package']}: cannot import prs_mocap (No module named 'prs_mocap'): "
            "install prs-mocap[render]==0.1.0 in the Python that runs `dask worker`",
            f"worker {names['two-threads']}: runs 2 threads; a render and the analysis expect "
            f"one core per worker: start workers with `dask worker {address} --nthreads 1`, "
            "one per core",
        ])
        assert sorted(p.name for p in study.rglob("*")) == ["draw-0", "scene.toml", "scene.toml"]
    finally:
        for name in ("no-package", "two-threads", "fit", "unfit-scheduler"):
            dask_procs.kill(name, 15)


def private_tmpfs(folder: Path) -> tuple[str, ...]:
    """A command prefix that runs the rest in its own mount namespace with an empty tmpfs
    over ``folder``: a worker on another filesystem (a node's local disk)."""
    unshare = ("unshare", "-m") if os.geteuid() == 0 else ("unshare", "-rm")
    probe = subprocess.run([*unshare, "true"], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"no mount namespace here ({probe.stderr.strip()})")
    return (*unshare, "--propagation", "private", "sh", "-c",
            'mount -t tmpfs tmpfs "$0" && exec "$@"', str(folder))


def test_a_worker_on_another_filesystem_and_no_blender(cluster, dask_procs, tmp_path):
    """A worker that sees an empty folder at STUDY's parent is named; --blender with a
    binary no worker has names them all; a scheduler nobody runs is named too."""
    hidden = tmp_path / "hidden"
    hidden.mkdir()
    fit = set(workers_by_name(cluster))
    dask_procs.worker(cluster, "elsewhere", prefix=private_tmpfs(hidden))
    try:
        names = wait_workers(cluster, fit | {"elsewhere"})
        code, out, err = finish(study_cli("--draws", "1", "--out", str(hidden / "study"),
                                          "--scheduler", cluster))
        assert code == 2, out[-2000:] + err[-2000:]
        assert error_lines(err) == [
            f"worker {names['elsewhere']}: does not see the study folder {hidden / 'study'} "
            "(cannot read its token file .prs-mocap-worker-check: No such file or directory): "
            "put STUDY on a filesystem every worker mounts at the same path"
        ]
        assert sorted(p.name for p in (hidden / "study").rglob("*")) == ["draw-0", "scene.toml",
                                                                         "scene.toml"]
        # a task that lands there anyway (a worker joining after the checks) is an error
        # of the study, not a failed draw
        from distributed import Client

        from prs_mocap.common.errors import ClusterError
        from prs_mocap.studies.tasks import prepare_draw

        run = hidden / "study" / "draw-0"
        with Client(cluster, timeout=60) as c:
            f = c.submit(prepare_draw, str(run), [], None, workers=[names["elsewhere"]],
                         allow_other_workers=False, pure=False)
            with pytest.raises(ClusterError) as e:
                f.result(timeout=600)
        assert str(e.value) == (f"worker {names['elsewhere']} does not see {run / 'scene.toml'}: "
                                "put STUDY on a filesystem every worker mounts at the same path")
    finally:
        dask_procs.kill("elsewhere", 15)
    fit = wait_workers(cluster, fit)
    code, out, err = finish(study_cli("--draws", "1", "--out", str(tmp_path / "b"), "--scheduler",
                                      cluster, "--blender", "/nonexistent/blender"))
    assert code == 2 and error_lines(err) == [
        f"workers {', '.join(sorted(fit.values()))}: cannot render: Blender not found: "
        "'/nonexistent/blender' (install Debian's 'blender' package or give --blender PATH to a "
        "Blender 3.4 or newer)"
    ], err
    nobody = f"tcp://127.0.0.1:{free_port()}"
    env = dict(os.environ, DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT="2s")
    code, out, err = finish(study_cli("--draws", "1", "--out", str(tmp_path / "c"), "--scheduler",
                                      nobody, env=env))
    assert code == 2 and error_lines(err) == [
        f"cannot reach the Dask scheduler at {nobody}: Timed out trying to connect to {nobody} "
        "after 2 s"
    ], err
