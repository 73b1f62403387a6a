"""`prs-mocap study` on a LocalCluster of 2 workers (tests/data/study_tiny.toml:
the mini plan, as_built's tolerances, 6 cameras, low samples).

- a 2-draw study equals `prs-mocap run` of each draw's scene.toml bit for bit
  (renders, reconstructions, cameras, parameters, evaluation);
- a rerun does nothing; a worker killed mid-render changes nothing;
- a draw with an unreachable pose is recorded with its reason, and the study goes on.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import threading
import time
import tomllib
from pathlib import Path

import pytest

from tests.helpers import prs_mocap

SCENE = "tests/data/study_tiny.toml"
FIXED = ["cameras/estimated.json", "cameras/covariance.json", "results/parameters_paper.json", "results/parameters_ml.json",
         "results/evaluation.json", "truth/parameters.json", "truth/poses.json"]


def result_files(run: Path) -> list[str]:
    """Every result of a draw that must not depend on where it was computed."""
    globs = ["renders/*/*.exr", "reconstruction/*.json", "truth/markers/*.json", "truth/visibility/*.json"]
    return FIXED + sorted(str(p.relative_to(run)) for g in globs for p in run.glob(g))


def assert_same_results(a: Path, b: Path) -> int:
    files = result_files(a)
    assert len(files) > 100 and files == result_files(b)
    for f in files:
        assert (a / f).read_bytes() == (b / f).read_bytes(), f"{a / f} != {b / f}"
    return len(files)


@pytest.fixture(scope="module")
def client():
    from distributed import Client

    from prs_mocap.studies.study import local_cluster
    with local_cluster(2) as cluster, Client(cluster) as c:
        yield c


@pytest.fixture
def study(tiny_study) -> tuple[Path, dict]:
    """The 2-draw study of SCENE (tests/conftest.py tiny_study, `prs-mocap study` on its
    own LocalCluster of 2 workers; read only) and its study.json, what run_study returns."""
    return tiny_study, json.loads((tiny_study / "study.json").read_text())


@pytest.mark.render
def test_study_equals_serial_runs(study, tmp_path):
    out, s = study
    assert s["counts"] == {"ok": 2, "failed": 0, "error": 0}, s["failures"]
    for k in range(2):
        serial = tmp_path / f"serial-{k}"
        p = prs_mocap("run", str(out / f"draw-{k}" / "scene.toml"), "--out", str(serial), check=False)
        assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
        assert_same_results(serial, out / f"draw-{k}")
    # two different builds (draw 1 is seed + 1) of one design: the same marker layout
    t0, t1 = (json.loads((out / f"draw-{k}" / "truth" / "parameters.json").read_text()) for k in range(2))
    assert t0["l"] != t1["l"]
    d0, d1 = (tomllib.loads((out / f"draw-{k}" / "design.toml").read_text()) for k in range(2))
    assert d0["markers"]["marker"] == d1["markers"]["marker"] and len(d0["markers"]["marker"]) == 3 + 3 * 7
    assert [d["seed"] for d in s["draws"]] == [2010, 2011]
    ml = s["summary"]["methods"]["ml"]
    # the tiny plan through 6 estimated cameras: ML within 2 mm on every point
    # parameter (the draws gave 0.56 and 0.59 mm); against the true platform
    # poses, the nominal model is off by the build tolerances (1.20 and 0.29 mm
    # RMS on these draws), the calibrated one by 0.09 and 0.03 mm: at least
    # halved on every draw, and below 0.15 mm
    assert ml["max_point_mm"]["max"] < 2.0
    assert ml["validation"]["against"] == ["true poses (world frame)"]
    assert ml["validation"]["nominal_position_rms_mm"]["min"] > 0.2
    assert ml["validation"]["calibrated_position_rms_mm"]["max"] < 0.15
    for d in s["draws"]:
        v = d["methods"]["ml"]["validation"]
        assert v["calibrated"]["position_rms_mm"] < v["nominal"]["position_rms_mm"] / 2, d["draw"]
    assert ml["normalised_point_errors"]["n"] == 2 * 19
    groups = ml["normalised_point_errors"]["by_group"]
    assert set(groups) == {"A", "S", "l", "r_p"} and sum(g["n"] for g in groups.values()) == 2 * 19
    assert groups["l"]["n"] == 2 * 3 and groups["r_p"]["n"] == 2
    assert (out / "report.html").stat().st_size > 20000
    tc = s["task_costs"]
    assert tc["render_tasks"] == 2 * 3 and 0 < tc["share_outside_images"] < 1


@pytest.mark.render
def test_rerun_does_only_what_is_missing(study, tmp_path):
    out = tmp_path / "study"         # a copy (file times kept): the study itself is shared
    shutil.copytree(study[0], out, symlinks=True)
    before = {k: (out / f"draw-{k}" / "result.json").stat().st_mtime_ns for k in range(2)}
    p = prs_mocap("study", SCENE, "--draws", "2", "--out", str(out))
    assert "2 done already, 0 to run" in p.stdout and "draws: 2 ok, 0 failed, 0 errors" in p.stdout
    assert before == {k: (out / f"draw-{k}" / "result.json").stat().st_mtime_ns for k in range(2)}
    bad = prs_mocap("study", "tests/data/mini.toml", "--draws", "2", "--out", str(out), check=False)
    assert bad.returncode == 2 and "holds a study of another scene" in bad.stderr


@pytest.mark.render
def test_killed_worker_changes_nothing(study, client, tmp_path):
    from prs_mocap.studies.study import run_study
    ref, _ = study
    out = tmp_path / "killed"
    box: dict = {}
    th = threading.Thread(target=lambda: box.setdefault("s", run_study(SCENE, out, 2, client=client,
                                                                        show_progress=False)))
    th.start()
    pids = client.run(os.getpid)                    # worker address -> pid
    victim = None
    deadline = time.monotonic() + 600
    while victim is None and time.monotonic() < deadline and th.is_alive():
        # a worker in the middle of a render task that has written some of its images
        for addr, keys in client.processing().items():
            if any(k.startswith("render-") for k in keys) and any(out.glob("draw-*/renders/*/*.exr")):
                victim = addr
                break
        time.sleep(0.2)
    assert victim is not None, "no render task seen running"
    os.kill(pids[victim], signal.SIGKILL)
    th.join(timeout=1200)
    assert not th.is_alive()
    s = box["s"]
    assert s["counts"] == {"ok": 2, "failed": 0, "error": 0}, s["failures"]
    assert pids[victim] not in client.run(os.getpid).values()     # the nanny started a new worker
    for k in range(2):
        assert_same_results(ref / f"draw-{k}", out / f"draw-{k}")


@pytest.mark.render
def test_failed_draw_is_recorded_and_the_study_goes_on(study, client, tmp_path):
    from prs_mocap.studies.study import run_study
    ref, _ = study
    # seed 2009 builds a manipulator that cannot reach seed 2009's validation.2 (its assembled
    # branch ends at tilt 29.0 deg, near max_tilt_deg 30, 97 % of the way there); its draw 1 is seed 2010 with the layout of 2010
    # (pinned in the scene), i.e. draw 0 of the study above, copied in as if an
    # earlier invocation had made it (its scene's plan pinned to seed 2009's, as this study pins it)
    scene = tmp_path / "tilt.toml"
    text = (ref / "draw-0" / "scene.toml").read_text()
    assert "layout_base_seed = 2010" in text and "validation_base_seed = 2010" in text
    text = text.replace("validation_base_seed = 2010", "validation_base_seed = 2009")
    scene.write_text(text.replace("seed = 2010", "seed = 2009", 1))
    out = tmp_path / "tilt"
    shutil.copytree(ref / "draw-0", out / "draw-1")
    (out / "draw-1" / "scene.toml").write_text(text)
    kept = (out / "draw-1" / "result.json").read_bytes()
    s = run_study(str(scene), out, 2, client=client, show_progress=False)
    assert s["counts"] == {"ok": 1, "failed": 1, "error": 0}
    (f,) = s["failures"]
    assert f["draw"] == 0 and f["seed"] == 2009 and f["stage"] == "prepare"
    assert "UnreachablePose" in f["reason"] and "max_tilt_deg" in f["reason"]
    assert json.loads((out / "draw-0" / "result.json").read_text())["status"] == "failed"
    assert (out / "draw-1" / "result.json").read_bytes() == kept           # not run again
    assert s["summary"]["methods"]["ml"]["n"] == 1
    assert "draw 0 (seed 2009) failed: prepare UnreachablePose" in (out / "report.html").read_text()


def test_batches_cover_every_capture_once():
    from prs_mocap.studies.study import plan_batches
    from prs_mocap.rig.scene import load_scene
    sc = load_scene("tests/data/mini.toml")
    for secs in (1.0, 30.0, 1e6):
        b = plan_batches("tests/data/mini.toml", None, secs)
        ids = [c for x in b for c in x.captures]
        assert len(ids) == len(set(ids)) == 1 + 3 + 9 + 2 + sc.wand.frames + 1
    # 60 wand frames x 8 cameras at 0.05 s: 24 s, one task at 30 s, 24 tasks at 1 s
    assert sum(x.kind == "wand" for x in plan_batches("tests/data/mini.toml", None, 30.0)) == 1
    assert sum(x.kind == "wand" for x in plan_batches("tests/data/mini.toml", None, 1.0)) == 30


def test_spec_and_seed_parsing():
    from prs_mocap.studies.study import draw_scene_text, parse_spec
    assert parse_spec("0.03mm,0.01deg") == {"position_mm": 0.03, "orientation_deg": 0.01}
    assert parse_spec("0.1mm") == {"position_mm": 0.1, "orientation_deg": None}
    with pytest.raises(ValueError, match="--spec"):
        parse_spec("0.1 inch")
    assert draw_scene_text('name = "x"\nseed = 12  # base\n\n[a]\nseed = 3\n', 20, "s") == \
        'name = "x"\nseed = 20\n\n[a]\nseed = 3\n'
    with pytest.raises(ValueError, match="no top-level 'seed"):
        draw_scene_text('name = "x"\n', 1, "s.toml")
    from prs_mocap.studies.study import pin_layout_text
    pinned = pin_layout_text('seed = 5\n[markers]  # m\nleg = 3\n', 5, "s")
    assert tomllib.loads(pinned)["markers"] == {"layout_base_seed": 5, "leg": 3}
    assert tomllib.loads(pin_layout_text('seed = 5\n[a]\nb = 1\n', 5, "s"))["markers"] == {"layout_base_seed": 5}
    kept = 'seed = 5\n[markers]\nlayout_base_seed = 9\n'
    assert pin_layout_text(kept, 5, "s") == kept                       # the scene's own choice stays


def test_draws_share_the_design_and_draw_their_builds(tmp_path):
    """Every draw's scene keeps the base scene's marker layout (a design quantity);
    the build (tolerances, cameras, L-frame placement) and the noise follow seed + k."""
    from prs_mocap.studies.study import write_draw_scenes
    from prs_mocap.rig.as_built import as_built_geometry
    from prs_mocap.rig.calibration_objects import lframe
    from prs_mocap.rig.design import design_dict, noise_seed
    from prs_mocap.rig.drawn_cameras import drawn_cameras
    from prs_mocap.rig.geometry import design_geometry
    from prs_mocap.rig.markers import marker_set
    from prs_mocap.rig.scene import load_scene
    rows = write_draw_scenes("tests/data/as_built_mini.toml", tmp_path / "s", 3)
    scenes = [load_scene(run / "scene.toml") for _, _, run in rows]
    assert [s.seed for s in scenes] == [4242, 4243, 4244]
    assert {s.markers.layout_base_seed for s in scenes} == {4242}
    assert {s.schedule.validation_base_seed for s in scenes} == {4242}
    # seed 4243 alone could not place its carriage markers before the restarts; pinned, it
    # never draws a layout of its own
    layouts = [design_dict(s, marker_set(s, design_geometry(s)))["markers"]["marker"] for s in scenes]
    assert layouts[0] == layouts[1] == layouts[2]
    base = load_scene("tests/data/as_built_mini.toml")
    assert layouts[0] == design_dict(base, marker_set(base, design_geometry(base)))["markers"]["marker"]
    legs = [tuple(leg.leg_length for leg in as_built_geometry(s).legs) for s in scenes]
    centres = [tuple(float(c.position_mm[0]) for c in drawn_cameras(s)) for s in scenes]
    placements = [lframe(s).placement[0, 3] for s in scenes]
    for draws in (legs, centres, placements, [noise_seed(s) for s in scenes]):
        assert len(set(draws)) == 3, draws                # every draw another build and noise
    # one plan for every build: the validation poses are the base scene's, as
    # planning/reach.py counts them
    from prs_mocap.rig.schedules import manipulator_captures
    plans = [[tuple(c.q) for c in manipulator_captures(s, design_geometry(s))] for s in [base] + scenes]
    assert plans[0] == plans[1] == plans[2] == plans[3]
