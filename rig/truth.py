"""Truth parameters in the paper's terms (Table 1), from any geometry.

Conventions (docs/architecture.md, "Conventions"):
- s_p[i]: direction of carriage i for increasing q_i.
- s_r[i]: revolute axis direction with y >= 0 (x > 0 when y = 0).
- A[i]: point of revolute axis i on the base xz-plane (y = 0) at the Phase I
  reference capture (k = 1, q = q_min); the closest point to the origin if the
  axis is parallel to that plane.
- S[i]: spherical joint centres at the home pose (all q = q_home).
- l[i]: distance from S[i] to revolute axis i at the home pose.
- r_p: mean distance of S[i] from their centroid.
- alpha_deg, beta_deg: directed angles about +z from s_p[0] to s_p[2] and from
  s_p[0] to s_p[1], in [0, 360).
Units: mm, degrees in the *_deg keys; every vector in the world frame (the
L-frame's), which is the base frame when the L-frame lies exactly on it.
"""

from __future__ import annotations

import numpy as np

from prs_mocap.rig.geometry import Geometry
from prs_mocap.rig.kinematics import forward, joint_centres


def canonical_axis(v: np.ndarray) -> np.ndarray:
    """Unit axis with the sign convention y >= 0 (x > 0 when y == 0, then z > 0)."""
    v = np.asarray(v, dtype=float) / np.linalg.norm(v)
    for c in (1, 0, 2):
        if abs(v[c]) > 1e-12:
            return v if v[c] > 0 else -v
    return v


def axis_point_on_xz(point: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Point of the line (point, direction) on the plane y = 0, or its point closest to the
    origin."""
    d = np.asarray(direction, dtype=float)
    if abs(d[1]) > 1e-9:
        return point - point[1] / d[1] * d
    d = d / np.linalg.norm(d)
    return point - (point @ d) * d


def directed_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle from a to b about +z (projected on xy), degrees in [0, 360)."""
    ang = np.degrees(np.arctan2(a[0] * b[1] - a[1] * b[0], a[0] * b[0] + a[1] * b[1]))
    return float(ang % 360.0)


def point_line_distance(p: np.ndarray, a: np.ndarray, d: np.ndarray) -> float:
    d = d / np.linalg.norm(d)
    return float(np.linalg.norm(np.cross(p - a, d)))


def truth_parameters(geom: Geometry, world_from_base: np.ndarray | None = None) -> dict:
    """The paper's parameters of ``geom`` plus the as-built extras (JSON-ready), in the
    world frame: ``world_from_base`` (4x4; None: identity) maps the base frame, where
    ``geom`` lives, to the world (L-frame) frame where the parameters are measured."""
    Tw = np.eye(4) if world_from_base is None else np.asarray(world_from_base, float)
    Rw, tw = Tw[:3, :3], Tw[:3, 3]
    q_ref = np.full(3, geom.q_min)
    q_home = np.full(3, geom.q_home)
    home = forward(geom, q_home)
    S = joint_centres(geom, home) @ Rw.T + tw
    s_p = [Rw @ leg.rail_dir / np.linalg.norm(leg.rail_dir) for leg in geom.legs]
    s_r = [canonical_axis(Rw @ leg.axis_dir) for leg in geom.legs]
    A = [
        axis_point_on_xz(Rw @ leg.axis_point(q_ref[i]) + tw, Rw @ leg.axis_dir)
        for i, leg in enumerate(geom.legs)
    ]
    l = [
        point_line_distance(S[i], Rw @ leg.axis_point(q_home[i]) + tw, Rw @ leg.axis_dir)
        for i, leg in enumerate(geom.legs)
    ]
    P = S.mean(axis=0)
    s_p, s_r, A, S = (
        [np.asarray(v) + 0.0 for v in x] for x in (s_p, s_r, A, S)
    )  # no -0.0 in files
    return {
        "s_p": [v.tolist() for v in s_p],
        "s_r": [v.tolist() for v in s_r],
        "A": [a.tolist() for a in A],
        "S": [v.tolist() for v in S],
        "l": l,
        "r_p": float(np.linalg.norm(S - P, axis=1).mean()),
        "alpha_deg": directed_angle_deg(s_p[0], s_p[2]),
        "beta_deg": directed_angle_deg(s_p[0], s_p[1]),
        "as_built": {
            "rail_origin": [(Rw @ leg.rail_origin + tw).tolist() for leg in geom.legs],
            "joint_platform": geom.joints_platform.tolist(),
            "leg_length": [leg.leg_length for leg in geom.legs],
            "q_offset": geom.q_offsets.tolist(),
            "home_pose": (Tw @ home.matrix()).tolist(),
            "world_from_base": Tw.tolist(),
        },
    }
