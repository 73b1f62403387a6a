"""The lab's cameras as built: the scene's nominal [cameras] with the seeded
[camera_tolerances] errors (render side and truth only; numpy only).

Per camera (scene order, seeded by the scene seed and the camera name, every
error drawn even when its sigma is 0 so that each sigma moves only its own error):
- focal length: lens_mm (1 + focal_pct/100 N(0,1)) (square pixels: fx = fy);
- principal point: (cx, cy) + principal_point_px N(0,1)^2, rendered as Blender shift;
- radial distortion: an odd lens (cameras/lens.py odd_polynomial) whose displacement
  at the image corner (the half-diagonal from the principal point) is
  distortion_corner_px (1 + spread U(-1,1)), barrel on even camera indices,
  pincushion on odd ones, rendered by Cycles' FISHEYE_LENS_POLYNOMIAL; the truth
  file also records the Brown k1 of about that displacement (brown_k1, first order);
- mounting: centre + position_mm N(0,1)^3; rotation by rotation_deg N(0,1) about
  a random axis (base frame).

Frames: the drawn pose is in the base frame (where Blender renders); the truth
files are in the world frame (the L-frame's, prs_mocap.rig.calibration_objects.world_from_base).
Units: mm, px, Blender camera conventions (docs/architecture.md, "Conventions").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from prs_mocap.rig.cameras import blender_rotation
from prs_mocap.common.rng import stable_rng
from prs_mocap.cameras.lens import PolynomialLens, odd_polynomial, opencv_fit
from prs_mocap.rig.scene import Scene

FLIP = np.diag([1.0, -1.0, -1.0])  # Blender camera axes -> OpenCV camera axes


@dataclass(frozen=True, eq=False)
class DrawnCamera:
    """One camera as built (render side).  rotation: R_bw (base frame), position_mm: base frame."""

    name: str
    width: int
    height: int
    sensor_width_mm: float
    lens_mm: float
    shift_x: float
    shift_y: float
    position_mm: np.ndarray
    rotation: np.ndarray
    brown_k1: float
    polynomial: np.ndarray | None  # Blender k0..k4; None: a perspective (pinhole) camera
    working_distance_mm: float  # depth of the nominal target in this camera

    @property
    def pixel_mm(self) -> float:
        return self.sensor_width_mm / self.width

    @property
    def f_px(self) -> float:
        return self.lens_mm / self.pixel_mm

    @property
    def principal_point(self) -> tuple[float, float]:
        W, H = self.width, self.height
        return (W - 1) / 2 - self.shift_x * W, (H - 1) / 2 + self.shift_y * W

    @property
    def lens(self) -> PolynomialLens | None:
        if self.polynomial is None:
            return None
        return PolynomialLens(self.polynomial, self.pixel_mm, *self.principal_point)

    def opencv_pose(self, world_from_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R, t) with Xc = R X + t for X in the world frame (mm)."""
        Rbw = world_from_base[:3, :3] @ self.rotation
        C = world_from_base[:3, :3] @ self.position_mm + world_from_base[:3, 3]
        R = FLIP @ Rbw.T
        return R, -R @ C

    def project(self, X_world: np.ndarray, world_from_base: np.ndarray) -> np.ndarray:
        """The exact rendered projection: world points (N, 3) mm -> pixels (N, 2)."""
        R, t = self.opencv_pose(world_from_base)
        Xc = np.asarray(X_world, float).reshape(-1, 3) @ R.T + t
        if self.lens is not None:
            return self.lens.project_camera(Xc)
        cx, cy = self.principal_point
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = self.f_px * Xc[:, :2] / Xc[:, 2:3] + [cx, cy]
        uv[Xc[:, 2] <= 0] = np.nan
        return uv

    def job_entry(self, strobe_radius_mm: float) -> dict:
        """The camera of a render job (blender/job.py schema; base frame)."""
        e = {
            "name": self.name,
            "lens_mm": self.lens_mm,
            "sensor_width_mm": self.sensor_width_mm,
            "shift_x": self.shift_x,
            "shift_y": self.shift_y,
            "position_mm": self.position_mm.tolist(),
            "rotation": self.rotation.tolist(),
            "strobe": {"radius_mm": strobe_radius_mm, "strength": 1.0},
        }
        if self.polynomial is not None:
            e["lens"] = {"polynomial": self.polynomial.tolist()}
        return e

    def truth_dict(self, world_from_base: np.ndarray) -> dict:
        """RUN/truth/cameras.json entry: the best OpenCV fit (K, dist, R, t; world frame),
        with the exact rendered lens and the fit's residual over the image."""
        R, t = self.opencv_pose(world_from_base)
        cx, cy = self.principal_point
        f = self.f_px
        lens = {
            "model": "pinhole",
            "focal_px": f,
            "principal_point_px": [cx, cy],
            "lens_mm": self.lens_mm,
            "pixel_mm": self.pixel_mm,
            "working_distance_mm": self.working_distance_mm,
        }
        if self.lens is None:
            K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
            dist, fit = np.zeros(5), {"rms_px": 0.0, "max_px": 0.0, "grid_points": 0}
        else:
            K, dist, fit = opencv_fit(self.lens, self.width, self.height)
            lens.update(
                model="fisheye_lens_polynomial",
                polynomial=self.polynomial.tolist(),
                brown_k1=self.brown_k1,
                corner_distortion_px=corner_distortion_px(self),
            )
        return {
            "name": self.name,
            "width": self.width,
            "height": self.height,
            "K": K.tolist(),
            "dist": dist.tolist(),
            "R": R.tolist(),
            "t": t.tolist(),
            "lens": lens,
            "opencv_fit": fit,
        }


def corner_distortion_px(cam: DrawnCamera) -> float:
    """Radial displacement (px, + outward) of the lens at the image corner's radius."""
    if cam.lens is None:
        return 0.0
    from prs_mocap.cameras.lens import theta_of_r

    cx, cy = cam.principal_point
    r = math.hypot(max(cx + 0.5, cam.width - 0.5 - cx), max(cy + 0.5, cam.height - 0.5 - cy))
    return float(r - cam.f_px * math.tan(theta_of_r(cam.polynomial, r * cam.pixel_mm)))


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * Kx + (1 - math.cos(angle)) * Kx @ Kx


def drawn_cameras(scene: Scene) -> list[DrawnCamera]:
    """Every camera of the scene as built (see the module docstring)."""
    tol, cams = scene.camera_tolerances, scene.cameras
    W, H = cams.width, cams.height
    out = []
    for i, spec in enumerate(cams.camera):
        rng = stable_rng(scene.seed, "camera", spec.name)
        e = rng.standard_normal(9)
        spread = rng.uniform(-1.0, 1.0)
        lens_mm = spec.lens_mm * (1 + tol.focal_pct / 100 * e[0])
        shift_x = spec.shift_x - tol.principal_point_px * e[1] / W
        shift_y = spec.shift_y + tol.principal_point_px * e[2] / W
        C = np.asarray(spec.position_mm, float) + tol.position_mm * e[3:6]
        Rbw = _rotation(
            e[6:9], math.radians(tol.rotation_deg) * rng.standard_normal()
        ) @ blender_rotation(spec.position_mm, spec.target_mm)
        cam = DrawnCamera(
            spec.name, W, H, cams.sensor_width_mm, lens_mm, shift_x, shift_y, C, Rbw, 0.0, None, 0.0
        )
        f = cam.f_px
        cx, cy = cam.principal_point
        r_corner = math.hypot(max(cx + 0.5, W - 0.5 - cx), max(cy + 0.5, H - 0.5 - cy))
        k1, poly = 0.0, None
        if tol.distortion_corner_px > 0:
            mag = tol.distortion_corner_px * (1 + tol.distortion_spread * spread)
            u = r_corner / f  # undistorted tan(theta) at the corner, to first order
            sign = -1.0 if i % 2 == 0 else 1.0
            k1 = (
                sign * mag / (f * u**3)
            )  # the Brown k1 of about that displacement (truth file, info)
            poly = odd_polynomial(f, sign * mag, r_corner, cam.pixel_mm)
        depth = float((FLIP @ Rbw.T @ (np.asarray(spec.target_mm, float) - C))[2])
        out.append(
            DrawnCamera(
                spec.name,
                W,
                H,
                cams.sensor_width_mm,
                lens_mm,
                shift_x,
                shift_y,
                C,
                Rbw,
                k1,
                poly,
                depth,
            )
        )
    return out


def drawn_by_name(scene: Scene) -> dict[str, DrawnCamera]:
    return {c.name: c for c in drawn_cameras(scene)}
