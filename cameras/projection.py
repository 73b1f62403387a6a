"""The one projection and distortion model of the cameras (OpenCV convention):
camera-frame points Xc (mm, +z forward, +y down) -> normalised x = Xc[:2] / Xc[2]
-> radial (k1, k2, k3) and tangential (p1, p2) distortion -> pixels through K
(fx, fy, skew, cx, cy; pixel centres on integer coordinates).

Every projection goes through :func:`project_camera_frame`: ``Camera.project``
and ``CameraGroup.project`` (one camera or all, per camera intrinsics) and the
bundle adjustment's residual (per observation intrinsics, vectorised over all
observations: the optimiser never builds Camera objects inside its residual).
The Gauss-Newton step of ``triangulation.refine_points`` evaluates the ideal
part (no distortion) inline with its Jacobian.  numpy only.
"""

from __future__ import annotations

import numpy as np

__all__ = ["project_camera_frame"]


def project_camera_frame(
    Xc: np.ndarray, fx, fy, skew, cx, cy, dist=None, min_z: float | None = None
) -> np.ndarray:
    """Camera-frame points Xc (..., 3) mm -> pixels (..., 2).

    fx, fy, skew, cx, cy (px) broadcast against Xc[..., 0] (scalars for one
    camera, (C, 1) for stacked cameras, (N,) per observation).  dist: None
    gives ideal (undistorted) pixels, else (k1, k2, p1, p2, k3), each
    broadcastable likewise.  Points with z <= 0 give NaN, unless ``min_z``
    (mm): then z is clamped to it, so that an optimiser's residual stays
    finite for a point that wanders behind a camera.
    """
    z = Xc[..., 2]
    if min_z is not None:
        z = np.where(z > min_z, z, min_z)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = Xc[..., 0] / z
        y = Xc[..., 1] / z
    if dist is None:
        u = fx * x + skew * y + cx
        v = fy * y + cy
    else:
        k1, k2, p1, p2, k3 = dist
        r2 = x * x + y * y
        rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        tx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        ty = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        # (fx x) rad + fx tx: the evaluation order of the bundle adjustment's residual
        u = fx * x * rad + fx * tx + skew * (y * rad + ty) + cx
        v = fy * y * rad + fy * ty + cy
    out = np.stack([u, v], axis=-1)
    if min_z is None:
        out[Xc[..., 2] <= 0] = np.nan
    return out
