"""Reach over the spec (planning/reach.py): the builds a scene's tolerances allow, and
which poses of its plan they miss, counted by the render side's own kinematics."""

from __future__ import annotations

import json

import numpy as np
import pytest

from prs_mocap.cli import main
from prs_mocap.lab.jobs import Lab
from prs_mocap.planning.reach import build_scene, plan_captures, propose, reach_over_spec
from prs_mocap.rig.as_built import as_built_geometry
from prs_mocap.rig.kinematics import UnreachablePose
from prs_mocap.rig.scene import load_scene, parse_scene
from prs_mocap.rig.schedules import Capture
from prs_mocap.studies.study import draw_scene_text

MINI = "tests/data/as_built_mini.toml"
BUILDS = 40  # as_built_mini misses phase2.3.1 in 1 of its first 40 builds (enough to test, seconds)


@pytest.fixture(scope="module")
def mini_reach():
    return load_scene(MINI), reach_over_spec(load_scene(MINI), BUILDS)


def test_an_ideal_manipulator_reaches_its_whole_plan():
    """Zero tolerances: every build is the design, which reaches its plan by construction."""
    r = reach_over_spec(load_scene("scenes/vandriel2009.toml"), 3)
    assert (r.reached, r.builds, r.failing) == (3, 3, ())


def test_build_k_is_study_draw_k():
    """The builds counted are the manipulators a study's draws render."""
    scene = load_scene(MINI)
    text = open(MINI).read()
    for k in (0, 7):
        drawn = parse_scene(draw_scene_text(text, scene.seed + k, MINI), MINI)
        a, b = as_built_geometry(drawn), as_built_geometry(build_scene(scene, k))
        for la, lb in zip(a.legs, b.legs):
            assert np.array_equal(la.rail_origin, lb.rail_origin)
            assert np.array_equal(la.joint_platform, lb.joint_platform)
            assert la.leg_length == lb.leg_length and la.q_offset == lb.q_offset


def test_every_missed_pose_is_one_the_render_side_cannot_pose(mini_reach):
    """Each failing (capture, build) raises in the render side's Lab.transforms, and every
    other build of the count poses the whole plan there."""
    scene, r = mini_reach
    assert 0 < r.reached < r.builds  # this spec loses builds: the count must see them
    failed = {k for f in r.failing for k in f.build_ids}
    assert len(failed) == r.builds - r.reached
    for f in r.failing:
        assert sum(f.reasons.values()) == f.builds
        assert set(f.reasons) <= set(UnreachablePose.REASONS)
        for k in f.build_ids:
            lab = Lab.from_scene(build_scene(scene, k))
            with pytest.raises(UnreachablePose):
                lab.transforms(lab.capture(f.capture))
    ok = next(k for k in range(r.builds) if k not in failed)
    lab = Lab.from_scene(build_scene(scene, ok))
    for c in plan_captures(build_scene(scene, ok)):
        lab.transforms(c)  # raises if unreachable


def test_interval_brackets_the_share(mini_reach):
    _, r = mini_reach
    assert r.lower95 < r.share < r.upper95
    assert 0.0 <= r.lower95 and r.upper95 <= 1.0


def test_plan_json_carries_the_reach(capsys):
    assert main(["plan", MINI, "--json", "--builds", "5"]) == 0
    reach = json.loads(capsys.readouterr().out)["reach"]
    assert set(reach) >= {"builds", "share", "lower95", "failing"}
    assert reach["builds"] == 5 and 0.0 <= reach["lower95"] <= reach["share"] <= 1.0


def test_bad_builds_is_a_one_line_usage_error(capsys):
    with pytest.raises(SystemExit) as e:
        main(["plan", MINI, "--builds", "-3"])
    assert e.value.code == 2
    assert "--builds must be a whole number >= 0, got '-3'" in capsys.readouterr().err


def test_proposals_are_the_nearest_poses_every_build_reaches(mini_reach):
    """Each proposed pose lies on the line from the missed q towards home, every counted
    build poses it (render side), and the step before it is still missed by one."""
    scene, r = mini_reach
    props = propose(scene, r)
    assert [p.capture for p in props] == [f.capture for f in r.failing]
    labs = [Lab.from_scene(build_scene(scene, k)) for k in range(r.builds)]
    home = np.full(3, labs[0].design.geometry.q_home)
    for p, f in zip(props, r.failing):
        q0, q = np.array(f.q_mm), np.array(p.q_mm)
        d = (home - q0) / np.abs(home - q0).max()
        assert np.allclose(q, q0 + p.shift_mm * d, atol=1e-4)  # on the line, rounded to 0.1 um
        for lab in labs:
            lab.transforms(Capture(p.capture, "general", q))  # raises if a build misses it
        before = q0 + (p.shift_mm - 0.5) * d
        missed = 0
        for lab in labs:
            try:
                lab.transforms(Capture(p.capture, "general", before))
            except UnreachablePose:
                missed += 1
        assert missed > 0
        if f.capture.startswith("phase2."):  # a Phase II end of the paper's schedule
            assert p.phase2_margin_mm == scene.schedule.phase2_margin_mm + p.shift_mm


def test_repaired_plan_is_reached_by_every_build_and_moves_only_missed_poses(mini_reach):
    """repair_plan moves exactly the poses some build misses, each to its proposal, and
    leaves a plan all counted builds reach; the count it returns is a fresh one."""
    from prs_mocap.planning.reach import meets_reach_target, min_target_builds, repair_plan
    scene, r = mini_reach
    caps = plan_captures(scene)
    rep = repair_plan(scene, caps, BUILDS)
    assert rep.first == r and r.failing                    # the plan as it came: one pose missed
    assert {p.capture for p in rep.moved} == {f.capture for f in r.failing}
    props = {p.capture: p for p in propose(scene, r)}
    for old, new in zip(caps, rep.captures):
        assert (old.id, old.kind) == (new.id, new.kind)
        want = props[old.id].q_mm if old.id in props else old.q
        assert np.array_equal(new.q, np.asarray(want, float))
    assert rep.reach == reach_over_spec(scene, BUILDS, rep.captures)
    assert (rep.reach.reached, rep.reach.failing) == (BUILDS, ())
    # 40 of 40 cannot show a 99 % lower bound; 381 of 381 is the fewest that can
    assert not meets_reach_target(rep.reach) and min_target_builds() == 381


def test_targets_refuse_too_few_builds_in_one_line(capsys, tmp_path):
    """--targets with fewer builds than can show the lower bound: a usage error, nothing written."""
    out = tmp_path / "p.toml"
    assert main(["plan", MINI, "--targets", "default", "--out", str(out), "--builds", "100"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--builds 100 is too few" in err and "at least 381" in err and "\n" not in err
    assert not out.exists()
