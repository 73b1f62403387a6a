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

import tests.blob_helper as bh
from tests.conftest import ROOT, prs_mocap

CAPTURE = "phase1.5"      # the highest Phase I pose: legs near vertical, most markers in view


def centroid_errors(run: Path, capture: str) -> np.ndarray:
    """Errors (px) of isolated, unoccluded marker blobs against truth projections, all cameras."""
    cams = bh.load_cameras(run / "truth" / "cameras.json")
    markers = json.loads((run / "truth" / "markers" / f"{capture}.json").read_text())["markers"]
    out = []
    for name, cam in cams.items():
        img = bh.read_exr(run / "renders" / capture / f"{name}.exr")
        # a blob under 90 % of the disc is a partly occluded crescent (0.86 of it is 1.1 px off)
        errs, _ = bh.match_markers(img, cam, markers, marker_diameter_mm=14.0, min_area_frac=0.9)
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


def test_killed_render_resumes_with_identical_files(tmp_path):
    args = ["render", "scenes/vandriel2009.toml", "--captures", "phase1.1,phase1.2", "--cameras", "cam1,cam2"]
    whole = tmp_path / "whole"
    prs_mocap(*args, "--out", str(whole))
    ref = _hashes(whole)
    assert len(ref) == 4
    cut = tmp_path / "cut"
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", *args, "--out", str(cut)], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    t0 = time.monotonic()
    while not ((cut / "renders").is_dir() and _hashes(cut)) and time.monotonic() - t0 < 300:
        time.sleep(0.05)                           # until the first final image lands
    os.killpg(proc.pid, signal.SIGKILL)            # the job and its Blender child, mid-render
    proc.wait()
    done = _hashes(cut)
    assert 1 <= len(done) < 4
    assert all(ref[k] == v for k, v in done.items())  # finished images are whole and final
    p = prs_mocap(*args, "--out", str(cut))
    assert p.stdout.count("skipped (exists)") == len(done)
    assert _hashes(cut) == ref
    assert not [q for q in (cut / "renders").rglob("*") if q.name.startswith(".")]   # temp files cleaned
