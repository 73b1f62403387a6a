"""The as-built laboratory (render side only): manufacturing and assembly errors
of the manipulator and markers glued by hand, drawn from the scene's tolerances
and seed.  The analysis side never imports this module (docs/architecture.md, "Two sides").

Units: mm; world frame of docs/architecture.md, "Conventions".
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from prs_mocap.common.rng import stable_rng
from prs_mocap.rig.geometry import Geometry, design_geometry
from prs_mocap.rig.markers import MarkerSet
from prs_mocap.rig.scene import Scene


def _tilt(v: np.ndarray, sigma_rad: float, rng: np.random.Generator) -> np.ndarray:
    """Rotate unit v by a N(0, sigma) angle about a random axis perpendicular to v."""
    if sigma_rad == 0.0:
        return v
    w = np.cross(v, rng.normal(size=3))
    w /= np.linalg.norm(w)
    ang = rng.normal(0.0, sigma_rad)
    out = np.cos(ang) * v + np.sin(ang) * np.cross(w, v)
    return out / np.linalg.norm(out)


def as_built_geometry(scene: Scene) -> Geometry:
    """The design with seeded manufacturing and assembly errors ([tolerances] sigmas).

    The same scene and seed always give the same manipulator.  Errors: rail
    direction and position, revolute axis misalignment, leg length, platform
    joint positions, actuator zero offsets.  With all sigmas 0 it equals the
    design.
    """
    tol = scene.tolerances
    base = design_geometry(scene)
    legs = []
    for i, leg in enumerate(base.legs):
        rng = stable_rng(scene.seed, "as_built", i)
        # draw every error even when its sigma is 0, so each sigma moves only its own error
        e = rng.normal(size=(6, 3))
        rail_dir = _tilt(leg.rail_dir, np.radians(tol.rail_direction_deg), rng)
        axis_dir = _tilt(leg.axis_dir, np.radians(tol.revolute_axis_deg), rng)
        legs.append(
            replace(
                leg,
                rail_origin=leg.rail_origin + tol.rail_position_mm * e[0],
                rail_dir=rail_dir,
                axis_dir=axis_dir,
                leg_length=leg.leg_length + tol.leg_length_mm * e[1, 0],
                joint_platform=leg.joint_platform + tol.platform_joint_mm * e[2],
                q_offset=tol.actuator_offset_mm * e[3, 0],
            )
        )
    return replace(base, legs=tuple(legs))


def glued_markers(scene: Scene, designed: MarkerSet) -> MarkerSet:
    """The markers where a hand glued them: each designed centre (body frame, mm)
    moved by an isotropic N(0, [markers] placement_mm) error, seeded per label."""
    sigma = scene.markers.placement_mm
    if sigma == 0.0 or not designed.labels:
        return designed
    err = np.array(
        [stable_rng(scene.seed, "glue", lab).normal(0.0, sigma, 3) for lab in designed.labels]
    )
    return replace(designed, local=designed.local + err)
