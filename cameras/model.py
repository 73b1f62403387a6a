"""Pinhole camera model (OpenCV convention) and camera-file I/O.

Convention: a world point X (mm, world = manipulator base frame, z up) maps to
camera coordinates Xc = R X + t (mm, +z forward, +y down), normalised
coordinates x = Xc[:2] / Xc[2], distorted with the OpenCV (k1, k2, p1, p2, k3)
model, then pixel = K [x_d, 1]. Pixel centres are on integer coordinates
(pixel (0, 0) is the centre of the top-left pixel).

"Ideal pixels" are undistorted pixel coordinates: K applied to undistorted
normalised coordinates. Epipolar geometry and triangulation work in ideal
pixels, so that their residuals are still in px.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import cv2
import numpy as np

from prs_mocap.common.errors import MocapError
from prs_mocap.common.geometry import rodrigues
from prs_mocap.common.io import write_json

from prs_mocap.cameras.projection import project_camera_frame

__all__ = [
    "Camera",
    "CameraGroup",
    "CameraFileError",
    "load_cameras",
    "save_cameras",
    "fundamental_matrix",
]


class CameraFileError(MocapError, ValueError):
    """Bad camera file or camera description (message names file and key)."""


def _as_array(value, shape: tuple[int, ...], what: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise CameraFileError(f"{what}: not numeric ({exc})") from None
    if arr.shape != shape:
        if arr.size == int(np.prod(shape)):
            arr = arr.reshape(shape)
        else:
            raise CameraFileError(f"{what}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise CameraFileError(f"{what}: contains non-finite values")
    return arr


@dataclass
class Camera:
    """One calibrated camera.

    name: camera id; width, height: image size (px);
    K: 3x3 intrinsics (px); dist: (k1, k2, p1, p2, k3) OpenCV distortion;
    R: 3x3 world->camera rotation; t: (3,) translation (mm), Xc = R X + t.
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        who = f"camera {self.name!r}"
        self.K = _as_array(self.K, (3, 3), f"{who} key 'K'")
        d = np.asarray(self.dist, dtype=np.float64).ravel()
        if d.size > 5 or d.size not in (0, 4, 5):
            raise CameraFileError(
                f"{who} key 'dist': expected 5 values (k1,k2,p1,p2,k3), got {d.size}"
            )
        self.dist = np.concatenate([d, np.zeros(5 - d.size)])
        if not np.all(np.isfinite(self.dist)):
            raise CameraFileError(f"{who} key 'dist': contains non-finite values")
        self.R = _as_array(self.R, (3, 3), f"{who} key 'R'")
        self.t = _as_array(self.t, (3,), f"{who} key 't'")
        if not np.allclose(self.R @ self.R.T, np.eye(3), atol=1e-6) or np.linalg.det(self.R) < 0:
            raise CameraFileError(f"{who} key 'R': not a rotation matrix")
        self.width = int(self.width)
        self.height = int(self.height)
        if self.width <= 0 or self.height <= 0:
            raise CameraFileError(f"{who} keys 'width'/'height': must be positive")
        if self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise CameraFileError(f"{who} key 'K': focal lengths must be positive")

    # ------------------------------------------------------------------ geometry
    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates (mm): C = -R^T t."""
        return -self.R.T @ self.t

    @property
    def P(self) -> np.ndarray:
        """3x4 projection matrix K [R | t] (ideal pixels, no distortion)."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0.0))

    def to_camera(self, X: np.ndarray) -> np.ndarray:
        """World points (N,3) mm -> camera-frame points (N,3) mm."""
        X = np.asarray(X, dtype=np.float64).reshape(-1, 3)
        return X @ self.R.T + self.t

    def distort(self, xn: np.ndarray) -> np.ndarray:
        """Undistorted normalised coords (N,2) -> distorted normalised coords (N,2)
        (the model of cameras/projection.py with K = I)."""
        if not self.has_distortion:
            return xn
        xn = np.asarray(xn, dtype=np.float64).reshape(-1, 2)
        return project_camera_frame(
            np.hstack([xn, np.ones((len(xn), 1))]), 1.0, 1.0, 0.0, 0.0, 0.0, self.dist
        )

    def project(self, X: np.ndarray, distort: bool = True) -> np.ndarray:
        """World points (N,3) mm -> pixels (N,2) (with distortion unless distort=False).

        Points behind the camera (z <= 0) give NaN.
        """
        K = self.K
        return project_camera_frame(
            self.to_camera(X),
            K[0, 0],
            K[1, 1],
            K[0, 1],
            K[0, 2],
            K[1, 2],
            self.dist if distort and self.has_distortion else None,
        )

    # ------------------------------------------------------------------ optimiser parameters
    def to_params(self) -> np.ndarray:
        """The 12 parameters a bundle adjustment moves: rotation vector (3, rad),
        t (3, mm), fx, fy, cx, cy (px), k1, k2 (zero skew; p1, p2, k3 are not
        parameters)."""
        rvec = cv2.Rodrigues(self.R)[0].ravel()
        K, d = self.K, self.dist
        return np.concatenate([rvec, self.t, [K[0, 0], K[1, 1], K[0, 2], K[1, 2], d[0], d[1]]])

    @classmethod
    def from_params(cls, name: str, width: int, height: int, p: np.ndarray) -> "Camera":
        """The camera of parameters p (12,) in the layout of :meth:`to_params`."""
        fx, fy, cx, cy, k1, k2 = p[6:12]
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
        return cls(name, width, height, K, [k1, k2, 0, 0, 0], rodrigues(p[:3])[0], p[3:6])

    def pixel_to_normalized(self, uv: np.ndarray) -> np.ndarray:
        """Distorted pixels (N,2) -> undistorted normalised coords (N,2).

        Iterative inversion of the distortion model (vectorised fixed point,
        converged to < 1e-12 for the distortions of machine-vision lenses).
        """
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        K = self.K
        yd = (uv[:, 1] - K[1, 2]) / K[1, 1]
        xd = (uv[:, 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
        if not self.has_distortion:
            return np.stack([xd, yd], axis=1)
        k1, k2, p1, p2, k3 = self.dist
        x, y = xd.copy(), yd.copy()
        for _ in range(30):
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
            dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
            x_new = (xd - dx) / radial
            y_new = (yd - dy) / radial
            done = np.nanmax(np.abs(x_new - x) + np.abs(y_new - y), initial=0.0) < 1e-14
            x, y = x_new, y_new
            if done:
                break
        return np.stack([x, y], axis=1)

    def undistort_points(self, uv: np.ndarray) -> np.ndarray:
        """Distorted pixels (N,2) -> ideal (undistorted) pixels (N,2), same K."""
        xn = self.pixel_to_normalized(uv)
        K = self.K
        return np.stack(
            [K[0, 0] * xn[:, 0] + K[0, 1] * xn[:, 1] + K[0, 2], K[1, 1] * xn[:, 1] + K[1, 2]],
            axis=1,
        )

    def rays(self, uv: np.ndarray) -> np.ndarray:
        """Distorted pixels (N,2) -> unit ray directions (N,3) in the world frame."""
        xn = self.pixel_to_normalized(uv)
        d = np.hstack([xn, np.ones((xn.shape[0], 1))]) @ self.R  # R^T d_cam
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Boolean mask of pixels (N,2) inside the image (pixel centres 0..W-1)."""
        uv = np.asarray(uv)
        return (
            (uv[:, 0] >= -0.5 + margin)
            & (uv[:, 0] <= self.width - 0.5 - margin)
            & (uv[:, 1] >= -0.5 + margin)
            & (uv[:, 1] <= self.height - 0.5 - margin)
        )

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "width": self.width,
            "height": self.height,
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "R": self.R.tolist(),
            "t": self.t.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict, where: str = "camera") -> "Camera":
        if not isinstance(d, dict):
            raise CameraFileError(f"{where}: expected an object, got {type(d).__name__}")
        missing = [k for k in ("name", "width", "height", "K", "R", "t") if k not in d]
        if missing:
            raise CameraFileError(f"{where}: missing key(s) {missing}")
        try:
            return cls(
                name=str(d["name"]),
                width=d["width"],
                height=d["height"],
                K=d["K"],
                dist=d.get("dist", [0.0] * 5),
                R=d["R"],
                t=d["t"],
            )
        except CameraFileError as exc:
            raise CameraFileError(f"{where}: {exc}") from None
        except (TypeError, ValueError) as exc:
            raise CameraFileError(f"{where}: {exc}") from None

    @classmethod
    def look_at(
        cls,
        name: str,
        center: Sequence[float],
        target: Sequence[float],
        fx: float,
        width: int = 659,
        height: int = 493,
        up: Sequence[float] = (0.0, 0.0, 1.0),
        dist: Sequence[float] | None = None,
    ) -> "Camera":
        """Camera at `center` (mm) looking at `target` (mm), image +y pointing away from `up`."""
        C = np.asarray(center, float)
        z = np.asarray(target, float) - C
        z /= np.linalg.norm(z)
        x = np.cross(z, np.asarray(up, float))
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])
        K = np.array([[fx, 0, (width - 1) / 2], [0, fx, (height - 1) / 2], [0, 0, 1.0]])
        return cls(name, width, height, K, np.zeros(5) if dist is None else dist, R, -R @ C)


def fundamental_matrix(a: Camera, b: Camera) -> np.ndarray:
    """F with x_b^T F x_a = 0 for ideal pixels x_a of camera a, x_b of camera b."""
    R = b.R @ a.R.T
    t = b.t - R @ a.t
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    E = tx @ R
    F = np.linalg.inv(b.K).T @ E @ np.linalg.inv(a.K)
    return F / np.linalg.norm(F)


class CameraGroup:
    """An ordered set of cameras and the multi-view math on them: projection into
    every camera, triangulation (linear DLT, Gauss-Newton refinement), reprojection
    errors, pairwise fundamental matrices.  The cameras' stacked arrays
    (``stacked``: R, t, K, ... as (C, ...) arrays) are built once per group; a
    group's cameras are not changed in place (an optimiser makes new ones,
    Camera.from_params)."""

    def __init__(self, cameras: Iterable[Camera]):
        self.cameras: list[Camera] = list(cameras)
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise CameraFileError(f"duplicate camera names: {names}")
        self.index = {n: i for i, n in enumerate(names)}
        self._F: dict[tuple[int, int], np.ndarray] = {}
        self._stacked = None
        self.P = np.stack([c.P for c in self.cameras]) if self.cameras else np.zeros((0, 3, 4))

    def __len__(self) -> int:
        return len(self.cameras)

    def __getitem__(self, key: int | str) -> Camera:
        return self.cameras[self.index[key] if isinstance(key, str) else key]

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def F(self, i: int, j: int) -> np.ndarray:
        """Fundamental matrix with x_j^T F x_i = 0 (ideal pixels)."""
        key = (i, j)
        if key not in self._F:
            self._F[key] = fundamental_matrix(self.cameras[i], self.cameras[j])
        return self._F[key]

    @property
    def stacked(self):
        """The stacked camera arrays of the multi-view math (triangulation._Geom), cached."""
        if self._stacked is None:
            from prs_mocap.reconstruction.triangulation import _Geom

            self._stacked = _Geom(self.cameras)
        return self._stacked

    def project(self, X: np.ndarray, distort: bool = True) -> np.ndarray:
        """World points (N,3) mm -> pixels (C,N,2) in every camera (ideal pixels with
        distort=False); NaN behind a camera."""
        g = self.stacked
        X = np.asarray(X, dtype=np.float64).reshape(-1, 3)
        Xc = np.matmul(X[None], g.RT) + g.t[:, None, :]
        dist = None
        if distort and any(c.has_distortion for c in self.cameras):
            dist = tuple(np.array([c.dist[k] for c in self.cameras])[:, None] for k in range(5))
        return project_camera_frame(Xc, g.fx, g.fy, g.sk, g.cx, g.cy, dist)

    def triangulate(self, uv: np.ndarray) -> np.ndarray:
        """Linear DLT of ideal pixels uv (C,N,2) (NaN: unseen) -> points (N,3) mm."""
        from prs_mocap.reconstruction.triangulation import triangulate_dlt

        return triangulate_dlt(self, uv)

    def refine(self, uv: np.ndarray, X0: np.ndarray | None = None, sigma=1.0, iterations: int = 6):
        """Gauss-Newton refinement of the points seen at ideal pixels uv (C,N,2)
        (triangulation.refine_points: points, covariances, residuals)."""
        from prs_mocap.reconstruction.triangulation import refine_points

        return refine_points(self, uv, X0, sigma, iterations)

    def reprojection_error(self, X: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """Distance (C,N) px between ideal pixels uv (C,N,2) and the projections of
        points X (N,3) mm; NaN where unseen."""
        return np.linalg.norm(uv - self.project(X, distort=False), axis=-1)


def load_cameras(path: str | os.PathLike) -> list[Camera]:
    """Read a camera file: a JSON list of {"name","width","height","K","dist","R","t"}."""
    path = os.fspath(path)
    try:
        with open(path, "r", encoding="utf-8") as fh:
            data = json.load(fh)
    except FileNotFoundError:
        raise CameraFileError(f"{path}: camera file not found") from None
    except json.JSONDecodeError as exc:
        raise CameraFileError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, list):
        raise CameraFileError(f"{path}: expected a JSON list of cameras, got {type(data).__name__}")
    cams = []
    for i, d in enumerate(data):
        name = d.get("name", "?") if isinstance(d, dict) else "?"
        cams.append(Camera.from_dict(d, where=f"{path}: camera [{i}] {name!r}"))
    names = [c.name for c in cams]
    if len(set(names)) != len(names):
        raise CameraFileError(f"{path}: duplicate camera names {names}")
    return cams


def save_cameras(path: str | os.PathLike, cams: Sequence[Camera]) -> None:
    """Write cameras atomically (prs_mocap.common.io)."""
    write_json(path, [c.to_dict() for c in cams], indent=2)
