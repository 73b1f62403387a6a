"""Inverse/forward kinematics of the 3-PRS on the ideal and the as-built geometry."""
from pathlib import Path

import numpy as np
import pytest

from prs_mocap.rig.as_built import as_built_geometry
from prs_mocap.common.rng import stable_rng
from prs_mocap.rig.geometry import design_geometry
from prs_mocap.rig.kinematics import UnreachablePose, forward, inverse, joint_centres, leg_elevations, residuals
from prs_mocap.rig.scene import load_scene
from prs_mocap.rig.schedules import phase2

IDEAL = load_scene("scenes/vandriel2009.toml")
BUILT = load_scene("scenes/as_built.toml")


def _random_poses(geom, n, seed):
    """n reachable (z, theta, phi) drawn uniformly; unreachable draws are re-drawn."""
    rng = stable_rng(seed, "poses")
    out = []
    while len(out) < n:
        z = rng.uniform(170, 270)
        theta = np.radians(rng.uniform(0, geom.max_tilt_deg))
        phi = rng.uniform(-np.pi, np.pi)
        try:
            q, pose = inverse(geom, z, theta, phi)
        except UnreachablePose:
            continue
        out.append((q, pose))
    return out


@pytest.mark.parametrize("scene", [IDEAL, BUILT], ids=["ideal", "as_built"])
def test_inverse_then_forward_closes_on_1000_poses(scene):
    geom = as_built_geometry(scene)
    worst = 0.0
    for q, pose in _random_poses(geom, 1000, scene.seed):
        # start FK far from the answer (level at mid height) so it solves, not just confirms
        fk = forward(geom, q)
        S0, S1 = joint_centres(geom, pose), joint_centres(geom, fk)
        worst = max(worst, np.abs(S1 - S0).max(), np.abs(fk.p - pose.p).max(),
                    100.0 * np.abs(fk.R - pose.R).max())   # rotation error x 100 mm lever arm
    # 1e-9 mm is the closure; Newton reaches ~1e-13 so this is not loose
    assert worst < 1e-9


def test_parasitic_motion_matches_closed_form():
    geom = design_geometry(IDEAL)
    rp = IDEAL.manipulator.platform_radius_mm
    for theta_deg in (1.0, 5.0, 12.0, 20.0, 28.0):
        for phi in np.linspace(-np.pi, np.pi, 7):
            th = np.radians(theta_deg)
            _, pose = inverse(geom, 230.0, th, phi, check=False)  # geometry, not travel
            assert np.hypot(pose.p[0], pose.p[1]) == pytest.approx(rp * (1 - np.cos(th)) / 2, abs=1e-9)


def test_as_built_differs_from_design_but_ideal_equals_design():
    d, b = design_geometry(BUILT), as_built_geometry(BUILT)
    q = np.array([40.0, 70.0, 90.0])
    shift = np.abs(forward(d, q).p - forward(b, q).p).max()
    assert 0.05 < shift < 10.0       # tolerances of 0.2-0.5 mm move the platform visibly, not wildly
    i0, i1 = design_geometry(IDEAL), as_built_geometry(IDEAL)
    assert np.abs(forward(i0, q).p - forward(i1, q).p).max() == 0.0


def _held_joint_drift(geom, scene):
    """Max displacement (mm) of the two held spherical joints over each Phase II session."""
    drift = []
    caps = phase2(scene, design_geometry(scene))
    for leg in (1, 2, 3):
        sess = [c for c in caps if c.session == leg]
        S = np.array([joint_centres(geom, forward(geom, c.q)) for c in sess])
        held = [i for i in range(3) if i != leg - 1]
        drift.append(np.linalg.norm(S[:, held] - S[0, held], axis=2).max())
    return np.array(drift)


def test_phase2_is_a_pure_rotation_about_the_held_joints_on_ideal_geometry():
    drift = _held_joint_drift(design_geometry(IDEAL), IDEAL)
    # a rigid motion that fixes two points is a rotation about the line through them
    assert drift.max() < 1e-9


def test_phase2_is_not_a_pure_rotation_on_as_built_geometry():
    drift = _held_joint_drift(as_built_geometry(BUILT), BUILT)
    print("as-built held-joint drift per session (mm):", drift)
    # the paper's assumption breaks by a measurable amount: well above numerical noise,
    # and of the order of the tolerances (0.2-0.5 mm) times the leg swing, not more
    assert drift.min() > 1e-4 and drift.max() < 5.0


def test_unreachable_poses_are_clear_errors():
    geom = design_geometry(IDEAL)
    with pytest.raises(UnreachablePose, match="outside its travel"):
        forward(geom, [0.0, 0.0, 130.0])
    with pytest.raises(UnreachablePose, match="tilt"):
        inverse(geom, 230.0, np.radians(45.0))
    with pytest.raises(UnreachablePose, match="no inverse kinematics solution"):
        inverse(geom, 400.0, 0.0)          # higher than the legs reach
    with pytest.raises(UnreachablePose, match="outside its travel"):
        inverse(geom, 280.0, 0.0)          # reachable by the legs, beyond the rails' travel


def test_residuals_vanish_at_solution():
    geom = as_built_geometry(BUILT)
    q = np.array([40.0, 60.0, 80.0])
    assert np.abs(residuals(geom, forward(geom, q), q)).max() < 1e-9


def test_forward_stays_on_the_assembled_branch(tmp_path):
    """Past the end of the assembled branch, forward() refuses instead of landing
    in another assembly mode (which mode Newton fell into depended on the CPU's
    rounding: tilt 37.9 deg on one machine, a leg 44.9 deg below the base plane on
    another).  The rig is study_tiny's seed 2009 build, whose branch towards this
    q (a validation pose of the design) ends 97 % of the way, at tilt 29 deg."""
    from prs_mocap.studies.study import pin_layout_text
    text = Path("tests/data/study_tiny.toml").read_text().replace("seed = 2010", "seed = 2009", 1)
    p = tmp_path / "s.toml"
    p.write_text(pin_layout_text(text, 2010, "s"))
    geom = as_built_geometry(load_scene(str(p)))
    q = np.array([1.247076, 0.814096, 56.368262])
    for check in (True, False):
        with pytest.raises(UnreachablePose, match="assembled branch.*max_tilt_deg 30"):
            forward(geom, q, check=check)
    # 90 % of the way is on the branch: a proper pose with every leg well above the base
    qm = np.full(3, q.mean())
    pose = forward(geom, qm + 0.9 * (q - qm), check=False)
    assert np.degrees(leg_elevations(geom, pose, qm + 0.9 * (q - qm))).min() > 25
    assert 20 < np.degrees(pose.tilt) < 30
