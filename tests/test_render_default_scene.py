"""Full-resolution renders of the default scene through both runtimes, and a killed render resumed."""
from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.helpers import ROOT, prs_mocap

from prs_mocap.lab import render_check as rc

pytestmark = pytest.mark.render          # every test here renders (or runs Blender)

CAPTURE = "phase1.5"      # the highest Phase I pose: legs near vertical, most markers in view


def centroid_errors(run: Path, capture: str) -> np.ndarray:
    """Errors (px) of isolated, unoccluded marker blobs against truth projections, all cameras."""
    cams = rc.load_truth_cameras(run / "truth" / "cameras.json")
    markers = json.loads((run / "truth" / "markers" / f"{capture}.json").read_text())["markers"]
    out = []
    for name, cam in cams.items():
        img = rc.read_exr(run / "renders" / capture / f"{name}.exr")
        # a blob under 90 % of the disc is a partly occluded crescent (0.86 of it is 1.1 px off)
        errs, _ = rc.match_markers(img, cam, markers, marker_diameter_mm=14.0, min_area_frac=0.9)
        out += [np.hypot(*e) for e in errs.values()]
    return np.array(out)


@pytest.fixture(scope="module")
def blender_run(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("b34") / "run"
    p = prs_mocap("render", "scenes/vandriel2009.toml", "--out", str(run), "--captures", CAPTURE,
                  "--blender", "blender", check=False)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    return run


@pytest.mark.parametrize("which", ["bpy", "blender"])
def test_default_scene_centroids(which, rendered_run, blender_run):
    run = rendered_run if which == "bpy" else blender_run
    e = centroid_errors(run, CAPTURE)
    print(f"{which}: {len(e)} isolated markers, RMS {np.sqrt(np.mean(e ** 2)):.4f} px, max {e.max():.4f} px")
    assert len(e) >= 40      # of 24 markers x 8 views, ~50 have no other blob within 3 diameters and are unoccluded
    # the figures: 0.05 px RMS, 0.15 px at most, at the default samples
    assert np.sqrt(np.mean(e ** 2)) <= 0.05 and e.max() <= 0.15


def _hashes(run: Path) -> dict[str, str]:
    """Final renders only: a killed job leaves hidden temp files (.<camera>.exr...tmp<pid>.exr),
    which the next run removes."""
    return {str(p.relative_to(run)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted((run / "renders").rglob("*.exr")) if not p.name.startswith(".")}


ARGS = ["render", "scenes/vandriel2009.toml", "--captures", "phase1.1,phase1.2", "--cameras", "cam1,cam2"]


@pytest.fixture(scope="module")
def whole_render(tmp_path_factory) -> dict[str, str]:
    """Hashes of the four images of ARGS rendered without interruption."""
    whole = tmp_path_factory.mktemp("whole") / "run"
    prs_mocap(*ARGS, "--out", str(whole))
    ref = _hashes(whole)
    assert len(ref) == 4
    return ref


def _descendants(pid: int) -> set[int]:
    """Pids of every live process below pid (from /proc)."""
    kids: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            kids.setdefault(ppid, []).append(int(d.name))
    out, todo = set(), [pid]
    while todo:
        for k in kids.get(todo.pop(), []):
            out.add(k)
            todo.append(k)
    return out


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _survivors(pids: set[int], grace_s: float = 5.0) -> list[int]:
    """The pids still alive after up to grace_s: a child may be inside a file write
    when its SIGTERM (or its parent-death signal) lands, measured < 0.2 s to go."""
    t0 = time.monotonic()
    while [p for p in pids if _alive(p)] and time.monotonic() - t0 < grace_s:
        time.sleep(0.05)
    return [p for p in pids if _alive(p)]


def _interrupt_after_first_image(argv: list[str], run: Path, sig: int, group: bool) -> tuple[int, set[int], str]:
    """Start prs-mocap argv, wait for the first final image in run, send sig to the
    command (group: to its whole process group, as the old test's SIGKILL did);
    returns (exit code, pids that were below the command, its stderr)."""
    proc = subprocess.Popen([sys.executable, "-m", "prs_mocap.cli", *argv], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    t0 = time.monotonic()
    while not ((run / "renders").is_dir() and _hashes(run)) and time.monotonic() - t0 < 600:
        time.sleep(0.05)                           # until the first final image lands
    below = _descendants(proc.pid)
    assert below, "no render child was running"
    if group:
        os.killpg(proc.pid, sig)                   # the job and its Blender child, mid-render
    else:
        os.kill(proc.pid, sig)                     # the command only: it must stop its child itself
    _, err = proc.communicate(timeout=120)
    return proc.returncode, below, err


def _no_partial_files(run: Path) -> list[Path]:
    return [q for q in run.rglob("*") if q.name.startswith(".") and "tmp" in q.name]


@pytest.mark.parametrize("sig,group", [(signal.SIGKILL, True), (signal.SIGTERM, False), (signal.SIGINT, False)],
                         ids=["SIGKILL-group", "SIGTERM", "SIGINT"])
def test_killed_render_resumes_with_identical_files(sig, group, whole_render, tmp_path):
    ref = whole_render
    cut = tmp_path / "cut"
    code, below, err = _interrupt_after_first_image([*ARGS, "--out", str(cut)], cut, sig, group)
    assert not _survivors(below), "render child survived"
    done = _hashes(cut)
    assert 1 <= len(done) < 4
    assert all(ref[k] == v for k, v in done.items())  # finished images are whole and final
    if not group:
        # SIGTERM / Ctrl-C: a clean stop, exit 128 + signal, one line, nothing partial left behind
        assert code == 128 + sig, err
        assert "rerun the same command to resume" in err and "Traceback" not in err, err
        assert not _no_partial_files(cut)
    p = prs_mocap(*ARGS, "--out", str(cut))
    assert p.stdout.count("skipped (exists)") == len(done)
    assert _hashes(cut) == ref
    assert not _no_partial_files(cut)              # temp files of a SIGKILLed job cleaned by the rerun


def test_sigterm_on_run_stops_blender_and_rerun_resumes(tmp_path):
    """`prs-mocap run` through Debian's Blender, SIGTERM mid-render: no Blender left,
    no partial file, the render stage not marked done; the rerun skips the finished
    images (then is stopped the same way)."""
    run = tmp_path / "run"
    argv = ["run", "scenes/vandriel2009.toml", "--out", str(run), "--blender", "/usr/bin/blender"]
    code, below, err = _interrupt_after_first_image(argv, run, signal.SIGTERM, group=False)
    assert code == 128 + signal.SIGTERM, err
    assert not _survivors(below), "Blender survived the SIGTERM"
    assert not _no_partial_files(run)
    assert not (run / ".stages" / "render_manipulator").exists()
    done = _hashes(run)
    assert done
    for name in done:
        assert rc.read_exr(run / name).shape == (493, 659)      # whole files
    proc = subprocess.Popen([sys.executable, "-m", "prs_mocap.cli", *argv], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    seen = []
    assert proc.stdout is not None
    for line in proc.stdout:
        seen.append(line)
        if "skipped (exists)" in line and sum("skipped (exists)" in s for s in seen) == len(done):
            break
    below = _descendants(proc.pid)
    os.kill(proc.pid, signal.SIGTERM)
    proc.communicate(timeout=120)
    assert sum("skipped (exists)" in s for s in seen) == len(done), "".join(seen[-20:])
    assert proc.returncode == 128 + signal.SIGTERM
    assert not _survivors(below)
    assert not _no_partial_files(run)
