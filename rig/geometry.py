"""3-PRS geometry: the data model and the design (nominal) manipulator, in the world (base) frame.

Each leg is a prismatic rail, a carriage carrying a revolute axis, and a leg of
fixed length ending in a spherical joint on the platform.  The revolute axis is
described by the centre of the circle that the spherical joint describes about
it (so the leg length is that circle's radius): at true actuator displacement
``d`` the centre is ``rail_origin + d * rail_dir``.  The commanded displacement
``q`` relates to the true one by ``d = q + q_offset`` (actuator zero offset).

The as-built manipulator (seeded tolerances) is built on the render side only,
by :mod:`prs_mocap.rig.as_built`.

Units: mm; directions are unit vectors; world frame of docs/architecture.md (z up, leg 1
on +x, leg 2 at 240 deg, leg 3 at 120 deg).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np

from prs_mocap.rig.scene import Scene


@dataclass(frozen=True, eq=False)
class LegGeometry:
    """One P-R-S chain.

    rail_origin: (3,) mm, world: revolute circle centre at true displacement 0.
    rail_dir: (3,) unit s_p, the carriage's motion for increasing q.
    axis_dir: (3,) unit s_r of the revolute axis (fixed to the carriage).
    leg_length: mm, spherical joint centre to revolute axis.
    joint_platform: (3,) mm, spherical joint centre in the platform frame.
    q_offset: mm, true displacement minus commanded displacement.
    """

    rail_origin: np.ndarray
    rail_dir: np.ndarray
    axis_dir: np.ndarray
    leg_length: float
    joint_platform: np.ndarray
    q_offset: float = 0.0

    def axis_point(self, q: float | np.ndarray) -> np.ndarray:
        """Circle centre (mm, world) at commanded displacement q (scalar or (N,))."""
        d = np.asarray(q, dtype=float)[..., None] + self.q_offset
        return self.rail_origin + d * self.rail_dir


class LegArrays(NamedTuple):
    """The three legs stacked row-wise, for vectorised kinematics."""

    c0: np.ndarray  # (3, 3) rail origins
    sp: np.ndarray  # (3, 3) rail directions
    sr: np.ndarray  # (3, 3) revolute axis directions
    L: np.ndarray  # (3,) leg lengths
    b: np.ndarray  # (3, 3) platform joints
    off: np.ndarray  # (3,) actuator zero offsets


@dataclass(frozen=True, eq=False)
class Geometry:
    """The whole manipulator plus its travel and workspace limits."""

    legs: tuple[LegGeometry, LegGeometry, LegGeometry]
    q_min: float
    q_max: float
    q_home: float
    max_tilt_deg: float
    min_leg_elevation_deg: float

    @property
    def joints_platform(self) -> np.ndarray:
        """(3, 3) spherical joint centres in the platform frame, one row per leg."""
        return np.array([leg.joint_platform for leg in self.legs])

    @property
    def q_offsets(self) -> np.ndarray:
        return np.array([leg.q_offset for leg in self.legs])

    @cached_property
    def arrays(self) -> LegArrays:
        L = self.legs
        return LegArrays(
            *(
                np.array([getattr(leg, k) for leg in L], dtype=float)
                for k in (
                    "rail_origin",
                    "rail_dir",
                    "axis_dir",
                    "leg_length",
                    "joint_platform",
                    "q_offset",
                )
            )
        )


def design_geometry(scene: Scene) -> Geometry:
    """The nominal manipulator of the scene's [manipulator] section."""
    m = scene.manipulator
    legs = []
    for az_deg in m.rail_azimuth_deg:
        a = np.radians(az_deg)
        u = np.array([np.cos(a), np.sin(a), 0.0])  # outward radial direction
        legs.append(
            LegGeometry(
                rail_origin=m.rail_radius_mm * u + np.array([0.0, 0.0, m.axis_height_mm]),
                rail_dir=-u,  # carriages move inward with q
                axis_dir=np.array([-np.sin(a), np.cos(a), 0.0]),  # z x u: tangential
                leg_length=m.leg_length_mm,
                joint_platform=m.platform_radius_mm * u,
            )
        )
    return Geometry(
        tuple(legs), m.q_min_mm, m.q_max_mm, m.q_home_mm, m.max_tilt_deg, m.min_leg_elevation_deg
    )
