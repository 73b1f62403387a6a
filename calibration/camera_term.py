"""The cameras' own uncertainty, carried into the kinematic parameters.

Every capture is triangulated with the same calibrated cameras, so a camera
error moves the markers of all captures together: a strain of the measured
space, an offset or a tilt of the world frame.  The per-capture marker
covariances cannot carry an error common to all captures, and the ML
covariance s^2 (J^T J)^-1 treats the captures as independent.  This module
adds the missing term to first order:

- a marker triangulated from views i (camera c_i, distorted centroid u_i,
  sigma_i) minimises sum_i |u_i - pi_i(X; c_i)|^2 / sigma_i^2, so a camera
  change dc moves it by dX = -H^-1 sum_i A_i^T B_i dc_i / sigma_i^2 with
  A_i = d pi_i / dX (2 x 3), B_i = d pi_i / dc_i (2 x 12) and
  H = sum_i A_i^T A_i / sigma_i^2;
- the ML solution moves by dz = -J^+ W dX (J its whitened Jacobian, W the
  whitening of each marker's covariance);
- so the parameters gain the covariance B_z C_cam B_z^T, C_cam the bundle's
  world-frame camera covariance (cameras/calibration/covariance.py), and the parameter
  keys G B_z C_cam B_z^T G^T.

The camera covariance is in the world frame the L-frame defines, so it holds
the world frame's own uncertainty too.

A marker's image has a centroid bias of its own that repeats from capture to
capture (the render's centroid floor, which more samples do not lower; in a
lab, the marker's shape and glue): ``view_bias_px`` per axis and per (marker
label, camera), shared by every capture.  It enters as the cameras do, with
dX = H^-1 A_i^T du_i / sigma_i^2 for view i, as more columns of the same
sensitivities with covariance view_bias_px^2 I.  Without it a large plan's
standard errors read too small against its achieved errors
(benchmarks/bench_plan_predictions.py --runs RUN sets the two side by side).
Units: mm, rad, px.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prs_mocap.cameras.covariance_file import N_CAM, CameraCovariance
from prs_mocap.cameras.model import Camera

from prs_mocap.calibration.observations import Observations

__all__ = [
    "CameraTerm",
    "marker_sensitivities",
    "camera_parameter_covariance",
    "common_covariance",
    "scatter_sensitivities",
]

_STEP_PARAM = np.array([1e-7] * 3 + [1e-4] * 3 + [1e-3] * 4 + [1e-6] * 2)  # rad, mm, px, 1
_STEP_X = 1e-3  # mm


@dataclass
class CameraTerm:
    """The calibrated cameras the markers were triangulated with, and their covariance."""

    cameras: list[Camera]
    covariance: CameraCovariance
    view_bias_px: float = 0.0  # per-axis centroid bias per (label, camera), common to all captures

    def __post_init__(self) -> None:
        missing = [c.name for c in self.cameras if c.name not in self.covariance.names]
        if missing:
            raise ValueError(f"camera covariance has no entry for camera(s) {missing}")
        if not self.view_bias_px >= 0:
            raise ValueError(f"view_bias_px must be >= 0, got {self.view_bias_px}")

    def parameter_covariance(self, n_labels: int) -> np.ndarray:
        """(P, P) covariance of the common parameters :func:`sensitivity_array` has columns
        for: the cameras' (12 K), then, when view_bias_px > 0, a bias per (label, camera, axis)."""
        return common_covariance(
            self.covariance.matrix, self.view_bias_px, n_labels, len(self.covariance.names)
        )


def common_covariance(
    cov_cam: np.ndarray, view_bias_px: float, n_labels: int, n_cameras: int
) -> np.ndarray:
    """block-diag(cov_cam, view_bias_px^2 I (2 n_labels n_cameras)); cov_cam alone when
    the bias is 0."""
    if view_bias_px <= 0:
        return cov_cam
    nb = 2 * n_labels * n_cameras
    P = len(cov_cam)
    out = np.zeros((P + nb, P + nb))
    out[:P, :P] = cov_cam
    out[P:, P:] = np.eye(nb) * view_bias_px**2
    return out


def _jacobians(cam: Camera, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """d pixel / d X (N, 2, 3) and d pixel / d camera parameters (N, 2, 12), by central
    differences of the camera's full (distorted) projection (steps far inside the
    linear range: 1e-3 mm, 1e-7 rad, 1e-4 mm, 1e-3 px, 1e-6)."""
    A = np.empty((len(X), 2, 3))
    for a in range(3):
        e = np.zeros(3)
        e[a] = _STEP_X
        A[:, :, a] = (cam.project(X + e) - cam.project(X - e)) / (2 * _STEP_X)
    p0 = cam.to_params()
    B = np.empty((len(X), 2, N_CAM))
    for k in range(N_CAM):
        pp, pm = p0.copy(), p0.copy()
        pp[k] += _STEP_PARAM[k]
        pm[k] -= _STEP_PARAM[k]
        cp = Camera.from_params(cam.name, cam.width, cam.height, pp)
        cm = Camera.from_params(cam.name, cam.width, cam.height, pm)
        B[:, :, k] = (cp.project(X) - cm.project(X)) / (2 * _STEP_PARAM[k])
    return A, B


def marker_sensitivities(
    cameras: list[Camera],
    X: np.ndarray,
    views: list[tuple[tuple[str, ...], np.ndarray]],
    order: list[str],
    with_views: bool = False,
):
    """dX / d camera parameters (N, 3, 12 K) of N markers X (N, 3) mm, each triangulated
    from ``views[n]`` = (camera names, centroid sigmas px); columns: the cameras of
    ``order`` (camera-major, PARAMS order per camera).  ``with_views``: also dX / d
    (centroid of its view in each camera) (N, 3, 2 K) (camera-major, u then v; zero
    where a camera does not see the marker), returned second."""
    X = np.asarray(X, float).reshape(-1, 3)
    N, K = len(X), len(order)
    col = {n: k for k, n in enumerate(order)}
    by_name = {c.name: c for c in cameras}
    W = np.zeros((N, K))  # 1 / sigma^2 of each view, 0 unseen
    for n, (names, sig) in enumerate(views):
        for name, s in zip(names, sig):
            if name not in col or name not in by_name:
                raise ValueError(f"marker {n}: view of unknown camera {name!r}")
            W[n, col[name]] = 1.0 / s**2
    H = np.zeros((N, 3, 3))
    G = np.zeros((N, 3, K, N_CAM))
    V = np.zeros((N, 3, K, 2))
    for k, name in enumerate(order):
        m = W[:, k] > 0
        if not np.any(m):
            continue
        A, B = _jacobians(by_name[name], X[m])
        w = W[m, k][:, None, None]
        H[m] += w * np.einsum("nai,naj->nij", A, A)
        G[m, :, k] = w * np.einsum("nai,nak->nik", A, B)
        V[m, :, k] = w * np.transpose(A, (0, 2, 1))
    S = -np.linalg.solve(H, G.reshape(N, 3, K * N_CAM))
    if not with_views:
        return S
    return S, np.linalg.solve(H, V.reshape(N, 3, 2 * K))


def camera_parameter_covariance(
    J: np.ndarray, W: np.ndarray, mask: np.ndarray, S: np.ndarray, cov_cam: np.ndarray
) -> np.ndarray:
    """Covariance the cameras add to the ML's free parameters.

    J (rows, m): whitened Jacobian at the solution (rows: the observed (capture,
    marker) coordinates in mask order); W (C, M, 3, 3) the whitening; mask (C, M);
    S (C, M, 3, P) the markers' camera sensitivities (zero where unobserved);
    cov_cam (P, P).  Returns (m, m)."""
    WS = np.einsum("cmab,cmbp->cmap", W, S)[mask].reshape(-1, S.shape[-1])
    U, sv, Vt = np.linalg.svd(J, full_matrices=False)
    Bz = -(Vt.T / sv) @ (U.T @ WS)  # dz / dc
    return Bz @ cov_cam @ Bz.T


def sensitivity_array(
    term: CameraTerm, obs: Observations, captures: list[str], labels: list[str], mask: np.ndarray
) -> np.ndarray:
    """(C, M, 3, P) sensitivities of the ML problem's observed markers (zero elsewhere) to the
    common parameters of ``term.parameter_covariance(len(labels))``: the cameras', then the
    view biases (label-major, then camera, then axis) when term.view_bias_px > 0;
    raises ValueError when an observed marker has no view record."""
    order = term.covariance.names
    idx, X, views = [], [], []
    for k, c in enumerate(captures):
        rec = (obs.views or {}).get(c, {})
        for n, lab in enumerate(labels):
            if not mask[k, n]:
                continue
            if lab not in rec:
                raise ValueError(f"capture {c}: marker {lab} has no view record")
            idx.append((k, n))
            X.append(obs.markers[c][lab])
            views.append(rec[lab])
    return scatter_sensitivities(
        term.cameras, mask.shape, idx, X, views, order, term.view_bias_px > 0
    )


def scatter_sensitivities(
    cameras: list[Camera],
    shape: tuple[int, int],
    idx: list[tuple[int, int]],
    X: list,
    views: list,
    order: list[str],
    view_bias: bool,
) -> np.ndarray:
    """(C, M, 3, P) sensitivities (see :func:`sensitivity_array`) of the markers (capture k,
    label n) = idx[i] at X[i] seen by views[i]; zero for the markers not in idx."""
    K, M = len(order), shape[1]
    P = N_CAM * K
    S = np.zeros(tuple(shape) + (3, P + (2 * M * K if view_bias else 0)))
    if not idx:
        return S
    k, n = np.array(idx).T
    if not view_bias:
        S[k, n] = marker_sensitivities(cameras, np.array(X), views, order)
        return S
    Sc, Sv = marker_sensitivities(cameras, np.array(X), views, order, with_views=True)
    S[k, n, :, :P] = Sc
    for lab in np.unique(n):  # label n's bias columns: P + 2 K n ...
        i = n == lab
        S[k[i], lab, :, P + 2 * K * lab : P + 2 * K * (lab + 1)] = Sv[i]
    return S
