"""Rigid-body geometry every layer shares (numpy only): skew matrices, rotation
vectors, the rotation taking +z to a direction, rigid and similarity fits of
point sets, the point nearest to lines.  Units are whatever the caller's
points are in (mm everywhere in this project); angles in radians.

One copy of each: rig/, reconstruction/, cameras/, calibration/ and the stages
import from here (blender/ keeps its own ``rotation_z_to``: it may import only
bpy, mathutils, numpy and the stdlib, docs/architecture.md, "Layout").
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "skew",
    "rotvec_to_matrix",
    "rodrigues",
    "rot_z",
    "rot_y",
    "rot_z_to",
    "kabsch",
    "umeyama",
    "closest_point_lines",
    "rotation_angle",
]


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix [v]x (3, 3): skew(v) @ u == cross(v, u)."""
    x, y, z = v
    return np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])


def rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of one rotation vector w (3,), rad (Rodrigues).

    The same rotation as :func:`rodrigues` of ``w[None]`` to ~1e-16; kept as
    its own evaluation order because the rig's poses (the render jobs) and the
    kinematic fits are pinned to it bit for bit."""
    th = np.linalg.norm(w)
    if th < 1e-15:
        return _I3 + skew(w)
    k = skew(w / th)
    return _I3 + np.sin(th) * k + (1 - np.cos(th)) * k @ k


_I3 = np.eye(3)
_I3.flags.writeable = False  # shared: every caller gets a new array from the sum


def rodrigues(rvec: np.ndarray) -> np.ndarray:
    """Batched Rodrigues: rotation vectors (n, 3) rad -> rotation matrices (n, 3, 3)."""
    rvec = np.atleast_2d(rvec)
    th = np.linalg.norm(rvec, axis=1)
    k = rvec / np.where(th > 1e-15, th, 1.0)[:, None]
    Kx = np.zeros((len(rvec), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2] = -k[:, 2], k[:, 1]
    Kx[:, 1, 0], Kx[:, 1, 2] = k[:, 2], -k[:, 0]
    Kx[:, 2, 0], Kx[:, 2, 1] = -k[:, 1], k[:, 0]
    s, c = np.sin(th)[:, None, None], np.cos(th)[:, None, None]
    return np.eye(3) + s * Kx + (1 - c) * (Kx @ Kx)


def rot_z(a: float) -> np.ndarray:
    """Rotation by a (rad) about +z."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def rot_y(a: float) -> np.ndarray:
    """Rotation by a (rad) about +y."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def rot_z_to(d: np.ndarray) -> np.ndarray:
    """Batched rotations whose third column is the unit vector of d (n, 3) -> (n, 3, 3)."""
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    helper = np.where(np.abs(d[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    x = np.cross(helper, d)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(d, x)
    return np.stack([x, y, d], axis=2)


def kabsch(
    A: np.ndarray, X: np.ndarray, w: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Rigid fit: R (3, 3), t (3,) minimising sum w |R A_k + t - X_k|^2
    (A, X: (n, 3) corresponding points, n >= 3 non-collinear; w: (n,) weights, default 1)."""
    w = np.ones(len(A)) if w is None else np.asarray(w, dtype=float)
    ca = (w @ A) / w.sum()
    cx = (w @ X) / w.sum()
    H = ((A - ca) * w[:, None]).T @ (X - cx)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, cx - R @ ca


def umeyama(
    src: np.ndarray, dst: np.ndarray, with_scale: bool = True
) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity fit (Umeyama 1991): s, R, t minimising sum |dst - (s R src + t)|^2;
    ``with_scale=False`` fixes s = 1 (a rigid fit, in Umeyama's evaluation order)."""
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    U, D, Vt = np.linalg.svd(b.T @ a / len(src))
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / (a**2).sum(1).mean()) if with_scale else 1.0
    return s, R, md - s * R @ ms


def closest_point_lines(points: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Point minimising the summed squared distances to lines (points[k], dirs[k]).

    For two lines this is the midpoint of their common perpendicular (the
    proper version of the paper's eq. 10-12).
    """
    M = np.zeros((3, 3))
    b = np.zeros(3)
    for a, d in zip(points, dirs):
        d = d / np.linalg.norm(d)
        P = np.eye(3) - np.outer(d, d)
        M += P
        b += P @ a
    return np.linalg.solve(M, b)


def rotation_angle(R: np.ndarray) -> float:
    """Angle (rad, [0, pi]) of rotation matrix R."""
    return float(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))
