"""Rigid bodies of the manipulator, their frames and their shapes.

Bodies: ``rail<i>`` (fixed), ``carriage<i>`` (translates along the rail),
``leg<i>`` (rotates about the revolute axis on the carriage), ``platform``,
and the fixed ``base`` plate.  Body frames (all right-handed, mm):

- rail i: origin at the revolute circle centre at true displacement 0,
  x = s_p, z = world z made orthogonal to s_p, y = z x x.
- carriage i: the rail frame translated by the true displacement along s_p.
- leg i: origin at the revolute circle centre, x toward the spherical joint,
  y = s_r, z = x x y.  The leg is the segment x in [0, l].
- platform: the platform frame of the geometry (spherical joints at b_i).

Shapes (boxes and cylinders in the body frame) are what Blender builds and
where markers are glued; ``shapes`` gives them in the render-job layout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prs_mocap.rig.geometry import Geometry
from prs_mocap.rig.kinematics import Pose, joint_centres
from prs_mocap.rig.scene import Scene

LEG_BODIES = ("rail", "carriage", "leg")


def body_names() -> list[str]:
    """All body names, parents before children."""
    return ["base"] + [f"{b}{i}" for i in (1, 2, 3) for b in LEG_BODIES] + ["platform"]


def parent_of(body: str) -> str | None:
    if body.startswith("carriage"):
        return "rail" + body[-1]
    if body.startswith("leg"):
        return "carriage" + body[-1]
    return None


def _frame(
    origin: np.ndarray,
    x: np.ndarray,
    y_hint: np.ndarray | None = None,
    z_hint: np.ndarray | None = None,
) -> np.ndarray:
    """4x4 frame with x exact and y (or z) from a hint made orthogonal."""
    x = x / np.linalg.norm(x)
    if y_hint is not None:
        y = y_hint - (y_hint @ x) * x
        y /= np.linalg.norm(y)
        z = np.cross(x, y)
    else:
        z = z_hint - (z_hint @ x) * x
        z /= np.linalg.norm(z)
        y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, origin
    return T


def body_transforms(geom: Geometry, q, pose: Pose) -> dict[str, np.ndarray]:
    """World 4x4 transform (mm) of every body for commanded q (3,) and platform pose."""
    q = np.asarray(q, dtype=float)
    S = joint_centres(geom, pose)
    up = np.array([0.0, 0.0, 1.0])
    out = {"base": np.eye(4)}
    for i, leg in enumerate(geom.legs, start=1):
        rail = _frame(leg.rail_origin, leg.rail_dir, z_hint=up)
        carriage = rail.copy()
        c = leg.axis_point(q[i - 1])
        carriage[:3, 3] = c
        out[f"rail{i}"] = rail
        out[f"carriage{i}"] = carriage
        out[f"leg{i}"] = _frame(c, S[i - 1] - c, y_hint=leg.axis_dir)
    out["platform"] = pose.matrix()
    return out


@dataclass(frozen=True)
class Shape:
    """A box (size_mm = 3 edges) or a cylinder (radius_mm, length_mm along local z),
    centred at ``matrix`` (4x4, body frame)."""

    kind: str
    matrix: np.ndarray
    size_mm: tuple[float, float, float] | None = None
    radius_mm: float | None = None
    length_mm: float | None = None

    def to_json(self) -> dict:
        d = {"kind": self.kind, "matrix": self.matrix.tolist()}
        if self.kind == "box":
            d["size_mm"] = list(self.size_mm)
        else:
            d["radius_mm"], d["length_mm"] = self.radius_mm, self.length_mm
        return d


def _at(x=0.0, y=0.0, z=0.0, R: np.ndarray | None = None) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = x, y, z
    return T


# cylinder along the body x axis: local z -> body x
_Z_TO_X = np.array([[0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0]])


def shapes(scene: Scene, geom: Geometry) -> dict[str, list[Shape]]:
    """Shapes of every body in its own frame, sized from the scene (mm)."""
    b = scene.bodies
    along, across, height = b.carriage_size_mm
    rail_w, rail_h = b.rail_size_mm
    out: dict[str, list[Shape]] = {}
    m = scene.manipulator
    out["base"] = [
        Shape(
            "cylinder",
            _at(z=m.axis_height_mm - height - rail_h - 10.0),
            radius_mm=m.rail_radius_mm + along / 2 + b.rail_margin_mm + 40.0,
            length_mm=20.0,
        )
    ]
    for i, leg in enumerate(geom.legs, start=1):
        x0 = geom.q_min - along / 2 - b.rail_margin_mm
        x1 = geom.q_max + along / 2 + b.rail_margin_mm
        out[f"rail{i}"] = [
            Shape(
                "box",
                _at(x=(x0 + x1) / 2, z=-height - rail_h / 2),
                size_mm=(x1 - x0, rail_w, rail_h),
            )
        ]
        out[f"carriage{i}"] = [Shape("box", _at(z=-height / 2), size_mm=(along, across, height))]
        out[f"leg{i}"] = [
            Shape(
                "cylinder",
                _at(x=leg.leg_length / 2, R=_Z_TO_X),
                radius_mm=b.leg_radius_mm,
                length_mm=leg.leg_length,
            )
        ]
    rp = float(np.linalg.norm(geom.joints_platform[:, :2], axis=1).max())
    out["platform"] = [
        Shape(
            "cylinder",
            _at(z=b.platform_thickness_mm / 2),
            radius_mm=rp + b.platform_margin_mm,
            length_mm=b.platform_thickness_mm,
        )
    ]
    return out
