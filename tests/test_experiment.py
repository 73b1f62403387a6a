"""`prs-mocap plan`: the marker precision model, the predicted SE, the pose propagation, the designed plan,
explicit schedules, and the paper's method skipped on a plan it cannot use."""
from __future__ import annotations

import dataclasses as dc
import json
from pathlib import Path

import numpy as np
import pytest

from prs_mocap.calibration.api import calibrate, evaluate
from prs_mocap.planning.design import design
from prs_mocap.planning.prediction import DEFAULT_LIMITS, Setup, expand_targets, joint_frame_sensitivity, predict
from prs_mocap.planning.marker_precision import frame_centroid_sigma_px
from prs_mocap.calibration.validation import geometry_from_parameters, joint_pose_errors
from prs_mocap.reconstruction.blobs import BlobConfig, detect_blobs
from prs_mocap.cameras.model import Camera
from prs_mocap.reconstruction.sensor import SensorModel
from prs_mocap.reconstruction.synthetic import render_markers
from prs_mocap.rig.as_built import as_built_geometry
from prs_mocap.rig.geometry import design_geometry
from prs_mocap.rig.scene import SceneError, load_scene, parse_scene
from prs_mocap.rig.schedules import manipulator_captures
from prs_mocap.rig.truth import truth_parameters

from tests.helpers import prs_mocap

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "scenes" / "vandriel2009.toml"


def test_frame_centroid_sigma_matches_sensor_monte_carlo():
    """The analytic per-frame centroid sigma against the sensor + blob detector on a synthetic disc.

    Tolerance 20 %: the model is the continuum limit (no pixel phase, dilated
    disc of radius r + 1) and 200 frames give the std to ~5 %.
    """
    sc = load_scene(SCENE)
    cam = Camera.look_at("c", (2000.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1212.0, 64, 64)
    sensor = SensorModel(**{f.name: getattr(sc.sensor, f.name) for f in dc.fields(sc.sensor)})
    cfg = BlobConfig(threshold=sc.blobs.threshold)
    for d, peak in ((2000.0, 1.0), (2600.0, (2000.0 / 2600.0) ** 2)):
        X = np.array([[2000.0 - d, 0.3, -0.2]])
        img = render_markers(cam, X, radius_mm=7.0, peak=peak)
        rng = np.random.default_rng(5)
        xs = []
        for fr in sensor.iter_frames(img, rng, n_frames=200):
            b = detect_blobs(fr, cfg)
            xs.append(b.xy[np.argmax(b.area)])
        mc = float(np.std(np.array(xs), axis=0, ddof=1).mean())
        r = 1212.0 * 7.0 / d
        model = float(frame_centroid_sigma_px(sc, np.array(r), np.array(peak)))
        assert model == pytest.approx(mc, rel=0.2), (d, model, mc)


@pytest.fixture(scope="module")
def paper_setup():
    sc = load_scene(SCENE)
    st = Setup.from_scene(sc)
    return sc, st, manipulator_captures(sc, st.design)


def test_prediction_of_the_paper_plan(paper_setup):
    """Every quantity is predicted, with observability indices and named weak directions; the
    paper plan's known weakness (A_2, A_3 along s_r) shows."""
    _, st, caps = paper_setup
    p = predict(st, caps)
    assert set(p.se) == set(expand_targets(DEFAULT_LIMITS))
    assert p.n_captures == 20
    # the modelled marker noise is of the order measured through the renders (0.0077 mm per
    # coordinate with the truth cameras, benchmarks/bench_plan_information.py): within 30 %
    assert 0.0077 * 0.7 < p.marker_sigma_mm < 0.0077 * 1.3
    assert p.se["A_2"] > 5 * p.se["A_1"] and p.se["A_2"] > DEFAULT_LIMITS["A_2"] / 3
    o = p.observability
    assert o["condition"] > 1 and 0 < o["O3"] < 1 and o["O1"] > 0
    assert abs(o["condition"] * o["O3"] - 1) < 1e-9
    assert all(w["parameters"][0]["name"] for w in p.weak)


def test_ml_errors_match_the_prediction(paper_setup):
    """Marker-level Monte Carlo: ML errors over 5 noise draws from the modelled covariances,
    normalised by the predicted SE, have RMS 0.75-1.3 (90 errors: the RMS of 90 unit normals
    is within 0.85-1.15 with >99 % probability; a 3D distance over sqrt(trace) likewise)."""
    from benchmarks.bench_plan_predictions import achieved, simulated_observations
    sc, st, caps = paper_setup
    cal = [c for c in caps if c.kind != "validation"]
    pred = predict(st, caps).se
    geom = as_built_geometry(sc)
    truth = json.loads(json.dumps(truth_parameters(geom)))
    ratios = []
    for seed in range(5):
        obs = simulated_observations(sc, st, geom, cal, np.random.default_rng(100 + seed))
        params = calibrate("ml", obs, cal, sc)
        ach = achieved(params, truth, geometry_from_parameters(params, st.design), geom, st.pose_grid())
        ratios += [ach[q] / pred[q] for q in pred]
    nrms = float(np.sqrt(np.mean(np.square(ratios))))
    assert 0.75 < nrms < 1.3, nrms


def test_joint_frame_sensitivity_matches_finite_differences(paper_setup):
    """The propagated pose change of a small parameter step equals the pose change of the stepped
    geometry (kabsch frame of the joints) to 2 % (second-order terms of a 1e-3 step)."""
    _, st, _ = paper_setup
    prob = st.problem(st.pose_grid()[:3])
    th, free, model = prob.th0, prob.free, prob.model
    q = st.pose_grid()[:3]
    D = joint_frame_sensitivity(model, th, free, q)              # (3, 6, P)
    rng = np.random.default_rng(0)
    kin = np.array([j for j, k in enumerate(free) if k < 36])
    step = np.zeros(len(free))
    step[kin] = rng.normal(0, 1e-3, len(kin))
    th2 = th.copy()
    th2[free] += step
    e = joint_pose_errors(model.geometry(th2), model.geometry(th), q)
    lin = np.einsum("nak,k->na", D, step)
    for n in range(3):
        pos = np.linalg.norm(lin[n, :3])
        ang = np.degrees(np.linalg.norm(lin[n, 3:]))
    e_pos = [np.linalg.norm(lin[n, :3]) for n in range(3)]
    e_ang = [np.degrees(np.linalg.norm(lin[n, 3:])) for n in range(3)]
    assert e["position_mm"]["max"] == pytest.approx(max(e_pos), rel=0.02)
    assert e["orientation_deg"]["max"] == pytest.approx(max(e_ang), rel=0.02)
    assert pos > 0 and ang > 0


def test_geometry_from_parameters_roundtrip():
    sc = load_scene(ROOT / "scenes" / "as_built.toml")
    g = as_built_geometry(sc)
    g2 = geometry_from_parameters(json.loads(json.dumps(truth_parameters(g))), design_geometry(sc))
    # inside the workspace: [10, 60, 100] is past a fold of this build (the tilt reaches
    # ~75 deg on the way), where Newton lands on another branch or none depending on the
    # BLAS kernel's rounding (it failed on a Zen 1 machine's OpenBLAS Haswell kernel)
    e = joint_pose_errors(g2, g, np.array([[30.0, 60.0, 90.0], [60.0, 60.0, 60.0]]))
    assert e["position_mm"]["max"] < 1e-9 and e["orientation_deg"]["max"] < 1e-7


def test_design_meets_loose_targets_and_reports_unmet_ones():
    """Loose targets: met with fewer captures than the budget; tight ones: unmet, named, and the
    estimated need exceeds the budget.  Few candidates and one marker layout keep it fast."""
    sc = load_scene(SCENE)
    loose = design(sc, {"A_2": 3.0, "A_3": 3.0, "s_r": 0.2}, max_captures=40, leg_options=(3,), n_candidates=40)
    assert loose.met and len(loose.captures) < 40 and not loose.unmet
    assert all(loose.se[q] <= loose.targets[q] for q in loose.targets)
    # beyond the budget (even without the camera term): the budget is spent, the need estimated
    tight = design(sc, {"s_r": 0.02}, max_captures=16, leg_options=(3,), n_candidates=40)
    assert not tight.met and len(tight.captures) == 16
    assert set(tight.unmet) <= {"s_r_1", "s_r_2", "s_r_3"} and tight.unmet
    assert tight.needed_captures > 16
    # below the camera calibration's floor whatever the wand wave (SE target 0.00067 deg; the
    # cameras alone give ~0.002 deg, most of it the L-frame's, which wand frames do not
    # lower): camera-limited, and no capture is added, since none can help
    floor = design(sc, {"s_r": 0.002}, max_captures=16, leg_options=(3,), n_candidates=40)
    assert not floor.met and len(floor.captures) == 12
    assert floor.unmet and all(floor.camera_share[q] > 1.0 for q in floor.unmet)
    assert all(0.0 <= floor.bias_fraction[q] <= 1.0 for q in floor.targets)
    with pytest.raises(ValueError, match="unknown target 'A_9'"):
        design(sc, {"A_9": 1.0})


def _with_schedule(text: str, schedule: str) -> str:
    out, skip = [], False
    for line in text.splitlines():
        if line.startswith("["):
            skip = line.strip() == "[schedule]"
        if not skip:
            out.append(line)
    return "\n".join(out) + "\n" + schedule


def test_explicit_schedule_loads_and_is_checked():
    text = SCENE.read_text()
    good = _with_schedule(text, "[schedule]\nvalidation_captures = 2\n"
                          '[[schedule.capture]]\nid = "general.1"\nkind = "general"\nq_mm = [40.0, 70.0, 100.0]\n'
                          '[[schedule.capture]]\nid = "phase2.3.1"\nkind = "phase2"\nq_mm = [60.0, 60.0, 50.0]\n')
    sc = parse_scene(good, "good.toml")
    caps = manipulator_captures(sc, design_geometry(sc))
    assert [c.id for c in caps] == ["general.1", "phase2.3.1", "validation.1", "validation.2"]
    assert caps[1].session == 3 and np.allclose(caps[0].q, [40, 70, 100])
    bad_id = good.replace('id = "general.1"', 'id = "general.x"')
    with pytest.raises(SceneError, match=r"schedule.capture\[0\].id'.*general.<k>"):
        parse_scene(bad_id, "bad.toml")
    bad_q = good.replace("q_mm = [40.0, 70.0, 100.0]", "q_mm = [40.0, 70.0, 130.0]")
    with pytest.raises(SceneError, match=r"schedule.capture\[0\].q_mm\[2\]'"):
        parse_scene(bad_q, "bad.toml")
    # inside the travel but outside the workspace (tilt / singularity): named by capture
    far = good.replace("q_mm = [40.0, 70.0, 100.0]", "q_mm = [0.0, 0.0, 120.0]")
    from prs_mocap.rig.kinematics import UnreachablePose
    with pytest.raises(UnreachablePose, match="general.1"):
        manipulator_captures(parse_scene(far, "far.toml"), design_geometry(sc))


def test_listed_validation_poses_replace_the_drawn_ones_and_the_base_seed_draws_them():
    """Validation captures in the list are the plan's (validation_captures unused); drawn
    ones follow [schedule] validation_base_seed, not the scene seed, when it is set."""
    text = SCENE.read_text()
    listed = _with_schedule(text, "[schedule]\nvalidation_captures = 4\n"
                            '[[schedule.capture]]\nid = "validation.1"\nkind = "validation"\nq_mm = [50.0, 55.0, 60.0]\n'
                            '[[schedule.capture]]\nid = "general.1"\nkind = "general"\nq_mm = [40.0, 70.0, 100.0]\n')
    sc = parse_scene(listed, "listed.toml")
    caps = manipulator_captures(sc, design_geometry(sc))
    assert [(c.id, c.kind) for c in caps] == [("general.1", "general"), ("validation.1", "validation")]
    assert [c.frame for c in caps] == [1, 2] and np.allclose(caps[1].q, [50, 55, 60])
    with pytest.raises(SceneError, match=r"schedule.capture\[0\].id'.*validation.<k>"):
        parse_scene(listed.replace('id = "validation.1"', 'id = "validation.0"'), "bad.toml")
    base = parse_scene(text, "a.toml")
    seed = base.seed
    other = parse_scene(text.replace(f"seed = {seed}", f"seed = {seed + 1}", 1), "b.toml")
    pinned = parse_scene(text.replace(f"seed = {seed}", f"seed = {seed + 1}", 1)
                         .replace("[schedule]", f"[schedule]\nvalidation_base_seed = {seed}", 1), "c.toml")
    val = [[tuple(c.q) for c in manipulator_captures(s, design_geometry(s)) if c.kind == "validation"]
           for s in (base, other, pinned)]
    assert val[0] == val[2] != val[1]


def test_plan_command_writes_a_runnable_scene_and_paper_is_skipped(tmp_path):
    """`prs-mocap plan --targets FILE --out` writes a scene that loads with its captures; a plan of
    general poses only goes through calibrate: ML runs, the paper's method is skipped with its reason."""
    targets = tmp_path / "t.toml"
    targets.write_text("A_2 = 3.0\nA_3 = 3.0\ns_r = 0.3\nl = 0.3\npose_position = 0.3\npose_orientation = 0.3\n")
    out = tmp_path / "planned.toml"
    built = ROOT / "scenes" / "as_built.toml"
    # 400 builds: the fewest that can show a 99 % lower bound is 381 (planning/reach.py)
    p = prs_mocap("plan", str(built), "--targets", str(targets), "--out", str(out), "--max-captures", "30",
                  "--builds", "400", "--json", check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    summary = json.loads(p.stdout)
    planned = load_scene(out)
    # every build of the spec reaches the written plan: the counted one, and counted again
    # from the file (listed validation poses included)
    from prs_mocap.planning.reach import reach_over_spec
    assert summary["reach"]["builds"] == 400 and summary["reach"]["share"] >= 0.995
    assert summary["reach"]["lower95"] >= 0.99
    designed = summary["reach"]["designed"]
    assert designed["builds"] == 400 and designed["reached"] <= summary["reach"]["reached"]
    assert bool(summary["reach"]["moved"]) == bool(designed["failing"])
    recount = reach_over_spec(planned, 400)
    assert recount.reached == summary["reach"]["reached"], recount.failing
    assert sum(c.kind == "validation" for c in planned.schedule.capture) == 10
    caps = manipulator_captures(planned, design_geometry(planned))
    assert sum(c.kind != "validation" for c in caps) == summary["captures"] <= 30
    assert summary["met"] and planned.markers.leg == summary["leg_markers"]
    # the same rig (seed and tolerances kept), and every planned pose reachable on it
    assert as_built_geometry(planned).legs[0].rail_origin.tolist() == as_built_geometry(load_scene(built)).legs[0].rail_origin.tolist()
    from prs_mocap.rig.kinematics import forward
    for c in caps:
        forward(as_built_geometry(planned), c.q)
    # general poses only (12 of the planner's candidates; loose targets may need none of them):
    # truth markers, then calibrate both ways
    from prs_mocap.planning.design import candidates
    gen = candidates(planned, design_geometry(planned), 12)[:12]
    sched = "[schedule]\nvalidation_captures = 0\n" + "".join(
        f'[[schedule.capture]]\nid = "general.{k + 1}"\nkind = "general"\nq_mm = [{", ".join(map(str, q))}]\n'
        for k, q in enumerate(gen))
    scene2 = tmp_path / "general.toml"
    scene2.write_text(_with_schedule(built.read_text(), sched))
    run = tmp_path / "run"
    p = prs_mocap("render", str(scene2), "--out", str(run), "--truth-only", check=False)
    assert p.returncode == 0, p.stderr
    p = prs_mocap("calibrate", str(run), "--method", "paper", "--markers", "truth", check=False)
    assert p.returncode == 0, p.stderr
    reason = json.loads((run / "results" / "skipped_paper.json").read_text())["reason"]
    assert "Phase I needs at least 3 captures" in reason and "cannot use this capture plan" in reason
    assert not (run / "results" / "parameters_paper.json").exists()
    p = prs_mocap("calibrate", str(run), "--method", "ml", "--markers", "truth", check=False)
    assert p.returncode == 0, p.stderr
    ml = json.loads((run / "results" / "parameters_ml.json").read_text())
    truth = json.loads((run / "truth" / "parameters.json").read_text())
    # exact markers of the as-built rig (0.5 mm / 0.3 deg tolerances): the fit, started from the
    # design, recovers the truth (1e-6 mm: LM to 1e-12 tolerances on exact data)
    e = evaluate(ml, truth)
    assert e["max_point_mm"] < 1e-6 and e["max_axis_deg"] < 1e-6
