"""Marker sets on the bodies, body transforms, and capture schedules."""
from itertools import combinations

import numpy as np

from prs_mocap.rig.bodies import body_names, body_transforms, parent_of
from prs_mocap.rig.as_built import as_built_geometry
from prs_mocap.rig.geometry import design_geometry
from prs_mocap.rig.kinematics import forward, joint_centres
from prs_mocap.rig.markers import marker_set
from prs_mocap.rig.scene import load_scene
from prs_mocap.rig.schedules import manipulator_captures

SCENE = load_scene("scenes/vandriel2009.toml")
BUILT = load_scene("scenes/as_built.toml")


def test_figure4_counts_and_labels():
    ms = marker_set(SCENE, design_geometry(SCENE))
    counts = {}
    for b in ms.bodies:
        counts[b] = counts.get(b, 0) + 1
    assert counts["platform"] == 3
    for i in (1, 2, 3):
        assert counts[f"leg{i}"] == 3 and counts[f"carriage{i}"] == 2 and counts[f"rail{i}"] == 2
    assert len(set(ms.labels)) == len(ms.labels) == 24
    assert "leg2.3" in ms.labels and "rail3.1" in ms.labels


def test_markers_sit_on_their_body_surfaces():
    g = design_geometry(SCENE)
    ms = marker_set(SCENE, g)
    off = SCENE.markers.stem_length_mm + SCENE.markers.diameter_mm / 2
    for k, body in enumerate(ms.bodies):
        p = ms.local[k]
        if body.startswith("leg"):
            # leg is the cylinder along body x: radial distance = leg radius + stem + marker radius
            assert abs(np.hypot(p[1], p[2]) - (SCENE.bodies.leg_radius_mm + off)) < 1e-9
            assert 0 < p[0] < g.legs[0].leg_length
        elif body == "platform":
            assert abs(p[2] - (SCENE.bodies.platform_thickness_mm + off)) < 1e-9
        elif body.startswith("carriage"):
            assert abs(p[2] - off) < 1e-9
    for body in set(ms.bodies):
        idx = ms.of_body(body)
        for a, b in combinations(idx, 2):
            assert np.linalg.norm(ms.local[a] - ms.local[b]) >= 3 * SCENE.markers.diameter_mm


def test_layout_is_seeded():
    a = marker_set(SCENE, design_geometry(SCENE)).local
    b = marker_set(SCENE, design_geometry(SCENE)).local
    assert np.array_equal(a, b)
    c = marker_set(BUILT, design_geometry(BUILT)).local
    assert not np.allclose(a, c)          # another scene seed, another arbitrary layout


def test_body_transforms_are_rigid_and_consistent():
    g = as_built_geometry(BUILT)
    q = np.array([30.0, 70.0, 50.0])
    pose = forward(g, q)
    T = body_transforms(g, q, pose)
    assert set(T) == set(body_names())
    for M in T.values():
        R = M[:3, :3]
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1.0)
    S = joint_centres(g, pose)
    for i, leg in enumerate(g.legs, start=1):
        # the spherical joint lies at x = l on the leg's axis
        tip = T[f"leg{i}"] @ np.array([leg.leg_length, 0, 0, 1.0])
        assert np.allclose(tip[:3], S[i - 1], atol=1e-9)
        # the carriage moved by the true displacement along the rail
        d = T[f"carriage{i}"][:3, 3] - T[f"rail{i}"][:3, 3]
        assert np.allclose(d, (q[i - 1] + leg.q_offset) * leg.rail_dir, atol=1e-12)
        assert parent_of(f"leg{i}") == f"carriage{i}" and parent_of(f"carriage{i}") == f"rail{i}"


def test_rail_markers_fixed_and_carriage_markers_translate():
    g = design_geometry(SCENE)
    ms = marker_set(SCENE, g)
    caps = manipulator_captures(SCENE, g)
    W = np.array([ms.world(body_transforms(g, c.q, forward(g, c.q))) for c in caps])
    rail = [k for k, b in enumerate(ms.bodies) if b.startswith("rail")]
    assert np.abs(W[:, rail] - W[0, rail]).max() == 0.0
    c1 = ms.of_body("carriage1")
    ph1 = [k for k, c in enumerate(caps) if c.kind == "phase1"]
    step = W[ph1[-1], c1] - W[ph1[0], c1]
    assert np.allclose(step, (g.q_max - g.q_min) * g.legs[0].rail_dir, atol=1e-9)


def test_schedule_shape():
    g = design_geometry(SCENE)
    caps = manipulator_captures(SCENE, g)
    ids = [c.id for c in caps]
    assert ids[:5] == [f"phase1.{k}" for k in range(1, 6)]
    assert [c.id for c in caps if c.kind == "phase2"][:2] == ["phase2.1.1", "phase2.1.2"]
    assert sum(c.kind == "phase2" for c in caps) == 15 and sum(c.kind == "validation" for c in caps) == 5
    assert [c.frame for c in caps] == list(range(1, len(caps) + 1))
    p1 = [c.q for c in caps if c.kind == "phase1"]
    assert np.allclose(p1[0], g.q_min) and np.allclose(p1[-1], g.q_max)
    for c in caps:
        if c.kind == "phase2":
            held = [i for i in range(3) if i != c.session - 1]
            assert np.allclose(c.q[held], g.q_home)
    # validation poses are reachable by the as-built manipulator too
    gb = as_built_geometry(BUILT)
    for c in manipulator_captures(BUILT, design_geometry(BUILT)):
        forward(gb, c.q)
