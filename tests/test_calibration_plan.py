"""Degenerate capture plans fail with a clear message naming the capture, leg or body;
observation loaders read both file schemas."""
from __future__ import annotations

import copy
import json
from dataclasses import replace

import numpy as np
import pytest

from prs_mocap.calibration import PlanError, calibrate, load_exact_markers, load_reconstruction
from prs_mocap.calibration.simulate import simulate_observations
from prs_mocap.rig.geometry import design_geometry
from prs_mocap.rig.scene import load_scene
from prs_mocap.rig.schedules import manipulator_captures


@pytest.fixture(scope="module")
def base():
    scene = load_scene("scenes/vandriel2009.toml")
    design = design_geometry(scene)
    caps = manipulator_captures(scene, design)
    return scene, caps, simulate_observations(scene, design, caps)


@pytest.mark.parametrize("method", ["paper", "ml"])
def test_too_few_phase1_captures(base, method):
    scene, caps, obs = base
    caps = [c for c in caps if c.id not in ("phase1.3", "phase1.4", "phase1.5")]
    with pytest.raises(PlanError, match=r"Phase I needs at least 3 captures, got 2 \(phase1.1, phase1.2\)"):
        calibrate(method, obs, caps, scene)


@pytest.mark.parametrize("method", ["paper", "ml"])
def test_too_few_session_captures(base, method):
    scene, caps, obs = base
    caps = [c for c in caps if not c.id.startswith("phase2.2.") or c.id in ("phase2.2.1", "phase2.2.5")]
    with pytest.raises(PlanError, match=r"Phase II session 2 \(leg 2 moving\) needs at least 3 captures, got 2"):
        calibrate(method, obs, caps, scene)


def test_leg_not_commanded_to_move(base):
    scene, caps, obs = base
    caps = [replace(c, q=np.array([c.q[0], 60.0, c.q[2]])) if c.kind == "phase1" else c for c in caps]
    with pytest.raises(PlanError, match=r"Phase I: leg 2 did not move \(commanded q2 range 0 mm"):
        calibrate("paper", obs, caps, scene)


def test_leg_not_moving_in_observations(base):
    scene, caps, obs = base
    obs = copy.deepcopy(obs)
    for k in range(1, 6):                       # carriage 3 markers frozen at their session start
        for lab in obs.labels("phase2.3.1", "carriage3"):
            obs.markers[f"phase2.3.{k}"][lab] = obs.markers["phase2.3.1"][lab]
    with pytest.raises(PlanError, match=r"Phase II session 3: leg 3 did not move \(its carriage markers moved 0 mm"):
        calibrate("ml", obs, caps, scene)


@pytest.mark.parametrize("method", ["paper", "ml"])
def test_body_without_markers(base, method):
    scene, caps, obs = base
    obs = copy.deepcopy(obs)
    for lab in obs.labels("phase2.1.3", "leg1"):
        del obs.markers["phase2.1.3"][lab]
    with pytest.raises(PlanError, match=r"capture phase2.1.3: body 'leg1' has 0 observed markers"):
        calibrate(method, obs, caps, scene)


def test_missing_capture(base):
    scene, caps, obs = base
    obs = copy.deepcopy(obs)
    del obs.markers["phase1.4"]
    with pytest.raises(PlanError, match=r"capture phase1.4: no marker observations"):
        calibrate("paper", obs, caps, scene)


def test_loaders_round_trip(base, tmp_path):
    scene, caps, obs = base
    rec, tru = tmp_path / "reconstruction", tmp_path / "truth"
    rec.mkdir()
    tru.mkdir()
    for c in caps:
        m = obs.markers[c.id]
        (tru / f"{c.id}.json").write_text(json.dumps({"capture": c.id, "markers": {k: v.tolist() for k, v in m.items()}}))
        (rec / f"{c.id}.json").write_text(json.dumps({"capture": c.id, "unlabelled": [], "markers": {
            k: {"xyz": v.tolist(), "cov": (np.eye(3) * 0.01).tolist(), "n_views": 4, "rms_px": 0.1} for k, v in m.items()}}))
    a = load_exact_markers(tru)
    b = load_reconstruction(rec)
    assert a.cov is None and b.cov is not None
    assert set(a.markers) == {c.id for c in caps}
    lab = "platform.2"
    assert np.array_equal(a.markers["phase1.3"][lab], obs.markers["phase1.3"][lab])
    assert np.allclose(b.cov["phase1.3"][lab], np.eye(3) * 0.01)
    r1, r2 = calibrate("paper", a, caps, scene), calibrate("paper", b, caps, scene)
    assert np.allclose(r1["S"], r2["S"])


@pytest.mark.parametrize("method", ["paper", "ml", "geometric"])
def test_result_is_json_ready(base, method):
    scene, caps, obs = base
    res = calibrate(method, obs, caps, scene)
    back = json.loads(json.dumps(res, allow_nan=False))
    for k in ("s_p", "s_r", "A", "S", "l", "r_p", "alpha_deg", "beta_deg"):
        assert k in back
    if method == "ml":
        for k in ("q_offset", "standard_errors", "covariance", "observability", "rank", "residual_rms_mm", "validation"):
            assert k in back


def test_unknown_method(base):
    scene, caps, obs = base
    with pytest.raises(ValueError, match="unknown calibration method 'foo'"):
        calibrate("foo", obs, caps, scene)
