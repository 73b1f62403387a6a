"""A damaged run directory: truncated or corrupt EXR and JSON files, a
missing camera file, a capture folder with one camera missing.

Each gets a clear one-line message naming the file: an error (exit 2, no
traceback) where the stage cannot go on, a warning and that view dropped where
one image is lost.  And nothing already written is lost: results on disk keep
their bytes, and no temporary file is left behind.  Real renders (the session's
rendered_run), the capture phase1.1 reconstructed with the truth cameras and 4
sensor frames (the frame count does not matter here, the file handling does)."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from prs_mocap.common.atomic import atomic_path, write_text_atomic
from tests.helpers import prs_mocap

CAPTURE = "phase1.1"
VICTIM = "cam3"


def _run_copy(src: Path, dst: Path) -> Path:
    """phase1.1 and mask renders copied (so they can be damaged), design with 4 sensor frames, truth cameras."""
    for cap in (CAPTURE, "mask"):
        shutil.copytree(src / "renders" / cap, dst / "renders" / cap)
    import tomllib

    from prs_mocap.rig.design import dump_toml
    shutil.copy(src / "scene.toml", dst / "scene.toml")
    shutil.copy(src / "plan.json", dst / "plan.json")
    design = tomllib.loads((src / "design.toml").read_text())
    design["sensor"]["frames"] = 4
    (dst / "design.toml").write_text(dump_toml(design))
    (dst / "truth").mkdir()
    shutil.copy(src / "truth" / "cameras.json", dst / "truth" / "cameras.json")
    return dst


@pytest.fixture(scope="module")
def baseline(rendered_run, tmp_path_factory) -> Path:
    run = _run_copy(rendered_run, tmp_path_factory.mktemp("fuzz") / "run")
    p = prs_mocap("reconstruct", str(run), "--cameras", "truth", "--captures", CAPTURE, check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    return run


def _clone(baseline: Path, dst: Path) -> Path:
    shutil.copytree(baseline, dst, symlinks=True)
    return dst


def _one_line_error(p, *names: str) -> str:
    assert p.returncode == 2, (p.returncode, p.stdout[-1500:], p.stderr[-1500:])
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    for n in names:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def _snapshot(run: Path) -> dict[str, bytes]:
    return {str(q.relative_to(run)): q.read_bytes() for q in sorted(run.rglob("*.json")) if q.is_file()}


def _no_temp_files(run: Path) -> list[Path]:
    return [q for q in run.rglob("*") if q.name.startswith(".") and "tmp" in q.name]


def _views(run: Path) -> tuple[int, int]:
    """(labelled markers, views used over all of them)."""
    rec = json.loads((run / "reconstruction" / f"{CAPTURE}.json").read_text())
    return len(rec["markers"]), sum(m["n_views"] for m in rec["markers"].values())


@pytest.mark.render
@pytest.mark.parametrize("damage", ["truncated", "garbage", "missing"])
def test_bad_image_drops_that_view_with_a_warning(baseline, tmp_path, damage):
    """One camera's image of a capture truncated, overwritten or absent: a warning naming
    the file, the capture reconstructed from the other seven views."""
    run = _clone(baseline, tmp_path / "run")
    (run / "reconstruction" / f"{CAPTURE}.json").unlink()
    exr = run / "renders" / CAPTURE / f"{VICTIM}.exr"
    data = exr.read_bytes()
    if damage == "truncated":
        exr.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        exr.write_bytes(np.random.default_rng(0).bytes(len(data)))
    else:
        exr.unlink()
    p = prs_mocap("reconstruct", str(run), "--cameras", "truth", "--captures", CAPTURE, check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    warn = [ln for ln in p.stdout.splitlines() if ln.strip().startswith("warning:")]
    assert len(warn) == 1 and str(exr) in warn[0] and repr(CAPTURE) in warn[0] and repr(VICTIM) in warn[0], p.stdout
    n_all, views_all = _views(baseline)
    n, views = _views(run)
    print(f"{damage}: {n}/{n_all} markers labelled, {views}/{views_all} views")
    assert views <= views_all - 10, (views, views_all)     # cam3 sees more than 10 markers: its views are gone
    assert n >= n_all - 2, (n, n_all)             # seven cameras still label (nearly) every marker


@pytest.mark.render
@pytest.mark.parametrize("what", ["truncated", "not a list", "missing"])
def test_bad_camera_file_is_one_line_and_loses_nothing(baseline, tmp_path, what):
    run = _clone(baseline, tmp_path / "run")
    cams = run / "truth" / "cameras.json"
    if what == "truncated":
        cams.write_text(cams.read_text()[:300])
    elif what == "not a list":
        cams.write_text('{"name": "cam1"}')
    else:
        cams.unlink()
    before = _snapshot(run)
    (run / "reconstruction" / f"{CAPTURE}.json").unlink()      # something to do, so the stage must read the cameras
    del before[f"reconstruction/{CAPTURE}.json"]
    p = prs_mocap("reconstruct", str(run), "--cameras", "truth", check=False)
    line = _one_line_error(p, str(cams))
    if what == "missing":
        assert "calibrate-cameras" in line                    # says what makes it
    assert _snapshot(run) == before and not _no_temp_files(run)


@pytest.mark.render
def test_corrupt_json_of_an_earlier_stage_is_named(baseline, tmp_path):
    """Truncated RUN/reconstruction/masks.json, cameras_used.json and <capture>.json,
    each read by a later command: one line naming the file; other files untouched."""
    cases = [("reconstruction/masks.json", ["reconstruct", "--cameras", "truth"]),
             ("reconstruction/cameras_used.json", ["reconstruct", "--cameras", "truth"]),
             (f"reconstruction/{CAPTURE}.json", ["calibrate", "--cameras", "truth"])]
    for k, (name, cmd) in enumerate(cases):
        run = _clone(baseline, tmp_path / f"run{k}")
        f = run / name
        f.write_text(f.read_text()[:40])
        if cmd[0] == "reconstruct":
            (run / "reconstruction" / f"{CAPTURE}.json").unlink()
        before = _snapshot(run)
        p = prs_mocap(cmd[0], str(run), *cmd[1:], check=False)
        _one_line_error(p, str(f))
        assert _snapshot(run) == before and not _no_temp_files(run), name


@pytest.mark.render
def test_corrupt_design_file_is_named(baseline, tmp_path):
    """The analysis reads design.toml (and plan.json), never scene.toml."""
    run = _clone(baseline, tmp_path / "run")
    scene = run / "design.toml"
    scene.write_text(scene.read_text()[:200] + "\n[[[ not toml\n")
    before = _snapshot(run)
    for cmd in (["reconstruct", "--cameras", "truth"], ["calibrate-cameras"], ["calibrate"]):
        _one_line_error(prs_mocap(cmd[0], str(run), *cmd[1:], check=False), str(scene))
    assert _snapshot(run) == before


def test_atomic_write_keeps_the_old_file_when_the_writer_dies(tmp_path):
    """A writer interrupted mid-file (an exception, as SIGTERM raises SystemExit in
    prs-mocap) leaves the previous file and no temporary file."""
    f = tmp_path / "out" / "result.json"
    write_text_atomic(f, '{"old": 1}\n')
    for exc in (RuntimeError("disk on fire"), SystemExit(143), KeyboardInterrupt()):
        with pytest.raises(type(exc)):
            with atomic_path(f) as tmp:
                tmp.write_text('{"new": ')
                raise exc
        assert f.read_text() == '{"old": 1}\n'
        assert sorted(q.name for q in f.parent.iterdir()) == ["result.json"]
    write_text_atomic(f, '{"new": 2}\n')
    assert json.loads(f.read_text()) == {"new": 2}
