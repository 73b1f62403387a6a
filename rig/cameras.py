"""The scene's cameras in Blender's and OpenCV's conventions (docs/architecture.md; numpy only).

A scene camera looks from ``position_mm`` to ``target_mm`` with world +z up
(+y for a camera looking straight down or up).  Blender: camera-to-world
rotation R_bw with columns X right, Y up, Z back.  OpenCV: pixel = K (R X + t),
fx = fy = lens * W / sensor_width, cx = (W-1)/2 - shift_x W,
cy = (H-1)/2 + shift_y W, R = diag(1,-1,-1) R_bw^T, t = -R C.
"""

from __future__ import annotations

import numpy as np

from prs_mocap.rig.scene import CameraSpec, Cameras


def blender_rotation(position, target) -> np.ndarray:
    """R_bw of a camera at position looking at target (mm, world)."""
    f = np.asarray(target, float) - np.asarray(position, float)
    f /= np.linalg.norm(f)
    up = np.array([0.0, 0.0, 1.0]) if abs(f[2]) < 0.999 else np.array([0.0, 1.0, 0.0])
    x = np.cross(f, up)
    x /= np.linalg.norm(x)
    z = -f
    return np.column_stack([x, np.cross(z, x), z])


def opencv_camera(spec: CameraSpec, cams: Cameras) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K, R, t) of a scene camera in the OpenCV convention (t in mm)."""
    W, H = cams.width, cams.height
    f = spec.lens_mm * W / cams.sensor_width_mm
    K = np.array(
        [
            [f, 0, (W - 1) / 2 - spec.shift_x * W],
            [0, f, (H - 1) / 2 + spec.shift_y * W],
            [0, 0, 1.0],
        ]
    )
    R = np.diag([1.0, -1.0, -1.0]) @ blender_rotation(spec.position_mm, spec.target_mm).T
    return K, R, -R @ np.asarray(spec.position_mm, float)
