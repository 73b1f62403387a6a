"""What a capture plan will tell before it is run: predicted standard errors of the ML fit.

The Fisher information of the ML calibration (calibration/ml.py) for a set of
captures (commanded q) and a marker layout, evaluated at the design geometry
(what a user knows before the lab), with each marker's capture-mean
covariance from the camera and sensor model of planning/marker_precision.py.
The predicted standard error (Cramer-Rao bound) of every reported parameter
and of the platform pose over the workspace follows from its inverse:

- A_i, S_i: sqrt(trace) of the 3x3 block (the RMS of the distance error, mm);
- s_p,i, s_r,i: sqrt(trace) of the unit vector's block (the RMS angle, deg);
- l_i, r_p: mm;
- pose: over a grid of reachable poses, the sensitivity of the pose of the
  spherical-joint triangle (centroid and least-squares rotation: a pose
  frame free of the fit's gauge) to the parameters through the kinematics
  (implicit function theorem on the six constraints), RMS over the grid of
  the position (mm) and orientation (deg) error.

Observability indices of the column-scaled Jacobian: condition number, O1
(Borm & Menq) and O3 = sigma_min / sigma_max; the weakly identified
directions are the right singular vectors of the smallest singular values,
named by their largest parameter components.
Units: mm, deg; world = base frame.
"""

from __future__ import annotations

import dataclasses as dc
from dataclasses import dataclass, field

import numpy as np

from prs_mocap.common.errors import UsageError
from prs_mocap.reconstruction.capture import ReconConfig
from prs_mocap.rig.design import Design
from prs_mocap.common.rng import stable_rng
from prs_mocap.rig.geometry import Geometry
from prs_mocap.rig.kinematics import UnreachablePose, condition_numbers, forward
from prs_mocap.rig.markers import MarkerSet
from prs_mocap.rig.scene import Scene
from prs_mocap.rig.schedules import Capture

from prs_mocap.calibration.ml import MODEL_BODIES, Problem, key_jacobian, key_names
from prs_mocap.calibration.model import B_, KIN_PER_LEG, N_KIN, MarkerLayout, build_model
from prs_mocap.calibration.observations import body_of
from prs_mocap.calibration.camera_term import common_covariance, scatter_sensitivities
from prs_mocap.planning.marker_precision import (
    CameraArrays,
    design_cameras,
    design_clearances,
    marker_information,
    nominal_cameras,
    planned_camera_covariance,
    view_sigmas,
)

# target quantity -> (key prefix, kind); kind: "vec" (3D distance), "dir" (unit vector,
# deg), "scalar"
QUANTITIES = (
    [(f"A_{i}", f"A[{i - 1}]", "vec") for i in (1, 2, 3)]
    + [(f"S_{i}", f"S[{i - 1}]", "vec") for i in (1, 2, 3)]
    + [(f"l_{i}", f"l[{i - 1}]", "scalar") for i in (1, 2, 3)]
    + [("r_p", "r_p", "scalar")]
    + [(f"s_p_{i}", f"s_p[{i - 1}]", "dir") for i in (1, 2, 3)]
    + [(f"s_r_{i}", f"s_r[{i - 1}]", "dir") for i in (1, 2, 3)]
)
POSE_QUANTITIES = ("pose_position", "pose_orientation")
UNITS = {
    **{q: ("deg" if k == "dir" else "mm") for q, _, k in QUANTITIES},
    "pose_position": "mm",
    "pose_orientation": "deg",
}

# default targets: the achieved error limits; the planner asks SE <= SE_FRACTION * limit
DEFAULT_LIMITS = {
    "pose_position": 0.01,
    "pose_orientation": 0.005,
    "S": 0.05,
    "A_1": 0.05,
    "A_2": 0.2,
    "A_3": 0.2,
    "l": 0.03,
    "r_p": 0.03,
    "s_p": 0.005,
    "s_r": 0.02,
}
SE_FRACTION = 1.0 / 3.0
POSE_GRID = 40  # reachable poses over which the pose error is averaged


def expand_targets(limits: dict[str, float]) -> dict[str, float]:
    """Group keys (S, l, s_p, s_r) -> per-quantity limits (S_1, S_2, ...); unknown keys raise."""
    names = [q for q, _, _ in QUANTITIES] + list(POSE_QUANTITIES)
    out: dict[str, float] = {}
    for k, v in limits.items():
        hits = [n for n in names if n == k or (n.rsplit("_", 1)[0] == k and n[-1].isdigit())]
        if not hits:
            known = ", ".join(sorted(set(DEFAULT_LIMITS) | set(names)))
            raise UsageError(f"unknown target '{k}' (expected one of: {known})")
        if not (isinstance(v, (int, float)) and v > 0):
            raise UsageError(f"target '{k}': expected a number > 0, got {v!r}")
        for n in hits:
            out[n] = float(v)
    return out


# ---------------------------------------------------------------- the information of a plan


@dataclass
class Setup:
    """Design, marker layout and cameras of a scene: everything the prediction needs."""

    scene: Scene
    design: Geometry
    markers: MarkerSet
    layout: MarkerLayout
    local: np.ndarray  # (M, 3) model markers in their body frames (design layout)
    normals: np.ndarray  # (M, 3) stem normals in the body frames
    cams: CameraArrays
    sigma_sys_px: float | None = None
    # include the camera calibration's own uncertainty (predicted) and the markers' view
    # biases (ReconConfig.view_bias_px; None: its default), as the ML does (camera_term.py)
    camera_term: bool = True
    view_bias_px: float | None = None
    hidden_views: bool = True  # the reconstruction's hidden-view rule on the design's bodies
    _grid: np.ndarray | None = field(default=None, repr=False)
    _camera_cov: object = field(default=None, repr=False)
    _clear: dict = field(default_factory=dict, repr=False)

    def clearances(self, q: np.ndarray, X: np.ndarray) -> np.ndarray | None:
        """(C, M, K) view clearances (precision.design_clearances) of the design's markers X
        (C, M, 3) at commanded q (C, 3), cached by q; None when hidden_views is off."""
        if not self.hidden_views:
            return None
        key = np.asarray(q, float).tobytes()
        if key not in self._clear:
            self._clear[key] = design_clearances(self.scene, self.design, self.cams, q, X)
        return self._clear[key]

    def camera_covariance(self):
        """The predicted world-frame covariance of the calibrated cameras (precision.py), cached."""
        if self._camera_cov is None:
            self._camera_cov = planned_camera_covariance(self.scene)
        return self._camera_cov

    @property
    def bias_px(self) -> float:
        return ReconConfig().view_bias_px if self.view_bias_px is None else self.view_bias_px

    def common_covariance(self, cameras: bool = True) -> np.ndarray:
        """(P, P) covariance of the parameters common to all captures that
        :meth:`camera_sensitivities` has columns for: the cameras', then the view biases;
        ``cameras=False``: the cameras' block zeroed (the view biases' part alone)."""
        cc = self.camera_covariance()
        C = common_covariance(cc.matrix, self.bias_px, len(self.layout.labels), len(cc.names))
        if not cameras:
            C = C.copy()
            C[: len(cc.matrix), : len(cc.matrix)] = 0.0
        return C

    def design_markers(self, prob: Problem) -> tuple[np.ndarray, np.ndarray]:
        """(X, normals): (C, M, 3) world centres (mm) and stem normals of the model markers
        at ``prob``'s parameters (th0) and commanded poses, the platform poses solved."""
        R, p = prob.solve_poses(prob.th0)
        X, _, fr = prob.model.predict(prob.th0, R, p, prob.q)
        nrm = np.stack(
            [fr[b][0] @ self.normals[n] for n, b in enumerate(self.layout.bodies)], axis=1
        )
        return X, nrm

    def camera_sensitivities(self, prob: Problem) -> np.ndarray:
        """(C, 3M, P) whitened d marker / d common parameters (the cameras', then the view
        biases per (label, camera)) of the design problem ``prob``'s captures (rows as its
        capture Jacobians'; zero where a marker is unseen)."""
        cc = self.camera_covariance()
        cams = design_cameras(self.scene)
        names = [c.name for c in cams]
        X, nrm = self.design_markers(prob)
        sig, _ = view_sigmas(
            self.scene, self.cams, X, nrm, self.sigma_sys_px, self.clearances(prob.q, X)
        )
        seen = np.isfinite(sig)
        ok = seen.sum(-1) >= 2
        idx = list(zip(*np.nonzero(ok)))
        views = [
            (tuple(names[k] for k in np.flatnonzero(seen[c, m])), sig[c, m][seen[c, m]])
            for c, m in idx
        ]
        S = scatter_sensitivities(
            cams, ok.shape, idx, list(X[ok]), views, cc.names, self.bias_px > 0
        )
        WS = np.einsum("cmab,cmbp->cmap", prob.W, S)
        return WS.reshape(len(prob.q), -1, WS.shape[-1])

    def capture_camera_sensitivities(self, q: np.ndarray, chunk: int = 200) -> np.ndarray:
        """(C, 3M, P_cam) :meth:`camera_sensitivities` for commanded q (C, 3)."""
        return np.concatenate(
            [
                self.camera_sensitivities(self.problem(q[s : s + chunk]))
                for s in range(0, len(q), chunk)
            ]
        )

    @classmethod
    def from_scene(cls, scene: Scene, sigma_sys_px: float | None = None) -> "Setup":
        return cls.from_design(Design.from_scene(scene), sigma_sys_px)

    @classmethod
    def from_design(cls, d: Design, sigma_sys_px: float | None = None) -> "Setup":
        """From what the user knows (prs_mocap.rig.design.Design: design.toml)."""
        ms = d.markers
        idx = [k for k, lab in enumerate(ms.labels) if body_of(lab) in MODEL_BODIES]
        idx.sort(
            key=lambda k: (
                MODEL_BODIES.index(body_of(ms.labels[k])),
                int(ms.labels[k].rsplit(".", 1)[1]),
            )
        )
        labs = [ms.labels[k] for k in idx]
        layout = MarkerLayout(labs, [body_of(s) for s in labs])
        return cls(
            d.scene,
            d.geometry,
            ms,
            layout,
            ms.local[idx],
            ms.normals[idx],
            nominal_cameras(d.scene),
            sigma_sys_px,
        )

    def problem(self, q: np.ndarray) -> Problem:
        """The ML problem at the design for commanded q (C, 3), whitened by the modelled marker
        covariances."""
        model, th = build_model(self.design, self.layout, self.design)
        th[N_KIN:] = self.local.ravel()
        C, M = len(q), len(self.layout.labels)
        fixed = set(model.gauge_fixed())
        free = np.array([k for k in range(model.n_params) if k not in fixed])
        prob = Problem(
            model,
            np.asarray(q, float),
            np.zeros((C, M, 3)),
            np.ones((C, M), bool),
            np.zeros((C, M, 3, 3)),
            th,
            free,
        )
        X, nrm = self.design_markers(prob)
        info, _ = marker_information(
            self.scene, self.cams, X, nrm, self.sigma_sys_px, self.clearances(prob.q, X)
        )
        # whitening W with W^T W = information (Cholesky of the information; zero where unseen)
        W = np.zeros_like(info)
        ok = np.linalg.det(info) > 0
        W[ok] = np.transpose(np.linalg.cholesky(info[ok]), (0, 2, 1))
        prob.W = W
        return prob

    def capture_jacobians(self, q: np.ndarray, chunk: int = 200) -> tuple[np.ndarray, Problem]:
        """(J (C, 3M, P) whitened per capture, the problem of the first chunk) for commanded
        q (C, 3)."""
        out, first = [], None
        for s in range(0, len(q), chunk):
            prob = self.problem(q[s : s + chunk])
            first = first or prob
            J = prob.jacobian_full(prob.th0)
            out.append(J.reshape(len(prob.q), -1, J.shape[1]))
        return np.concatenate(out), first

    def pose_grid(self, n: int = POSE_GRID) -> np.ndarray:
        """(n, 3) commanded q of seeded reachable poses spread over the workspace (design model)."""
        if self._grid is None or len(self._grid) != n:
            self._grid = candidate_q(self.design, n, "pose grid", self.scene.seed)
        return self._grid

    def quantity_rows(self, prob: Problem, n_grid: int = POSE_GRID) -> dict[str, np.ndarray]:
        """Each target quantity's rows H (k, P): variance = sum of diag(H Cov H^T) (mm^2 or
        deg^2)."""
        th, free, model = prob.th0, prob.free, prob.model
        G = key_jacobian(model, th, free)
        names = key_names()
        rows: dict[str, np.ndarray] = {}
        for q, key, kind in QUANTITIES:
            if kind == "scalar":
                ix = [names.index(key)]
            else:
                ix = [names.index(f"{key}.{a}") for a in "xyz"]
            H = G[ix]
            rows[q] = np.degrees(H) if kind == "dir" else H
        dpose = joint_frame_sensitivity(model, th, free, self.pose_grid(n_grid))  # (n, 6, P)
        ng = len(dpose)
        rows["pose_position"] = dpose[:, :3].reshape(-1, len(free)) / np.sqrt(ng)
        rows["pose_orientation"] = np.degrees(dpose[:, 3:].reshape(-1, len(free))) / np.sqrt(ng)
        return rows


_CANDIDATE_CACHE: dict = {}
TILT_MARGIN_DEG = 3.0  # planned poses keep this far inside max_tilt_deg ...
ELEVATION_MARGIN_DEG = 3.0  # ... and above min_leg_elevation_deg
MAX_CANDIDATE_CONDITION = (
    25.0  # half the kinematics' singularity limit (prs_mocap.rig.kinematics.MAX_FORWARD_CONDITION)
)


def candidate_q(
    design: Geometry,
    n: int,
    tag: str,
    seed: int,
    max_draws: int = 200000,
    robust: tuple[Geometry, ...] = (),
) -> np.ndarray:
    """(n, 3) seeded commanded q, uniform over the travel cube, kept when the design model reaches
    them inside the workspace and singularity margins (prs_mocap.rig.kinematics.check_pose,
    with the margins below), and every geometry of ``robust`` (draws within the scene's
    tolerances) reaches them."""
    key = (n, tag, seed, max_draws) + tuple(
        (
            g.q_min,
            g.q_max,
            g.max_tilt_deg,
            g.min_leg_elevation_deg,
            b"".join(np.asarray(v, float).tobytes() for v in g.arrays),
        )
        for g in (design,) + tuple(robust)
    )
    if key not in _CANDIDATE_CACHE:
        _CANDIDATE_CACHE[key] = _draw_q(design, n, tag, seed, max_draws, tuple(robust))
    return _CANDIDATE_CACHE[key].copy()


def robust_geometries(scene: Scene, n: int = 4) -> tuple[Geometry, ...]:
    """n rigs drawn within the scene's [tolerances] (what a user knows of the build), seeded apart
    from the scene's own draw; none when the tolerances are zero.  Planning only (`prs-mocap
    plan SCENE`, before a lab exists): hypothetical builds from the tolerance specification,
    never a run's truth; `prs-mocap analyse` does not reach it."""
    from prs_mocap.rig.as_built import as_built_geometry

    t = scene.tolerances
    if not any(getattr(t, f.name) for f in dc.fields(t)):
        return ()
    return tuple(
        as_built_geometry(
            dc.replace(scene, seed=int(stable_rng(scene.seed, "robust", k).integers(2**31)))
        )
        for k in range(n)
    )


def _draw_q(
    design: Geometry, n: int, tag: str, seed: int, max_draws: int, robust: tuple[Geometry, ...] = ()
) -> np.ndarray:
    rng = stable_rng(seed, "experiment", tag)
    # the built rig differs from the design by its tolerances, and optimal designs go to the
    # edge of the workspace: keep margins inside the tilt and elevation limits and away from
    # forward singularities, so that every planned pose is reachable on the real rig too
    inner = dc.replace(
        design,
        max_tilt_deg=design.max_tilt_deg - TILT_MARGIN_DEG,
        min_leg_elevation_deg=design.min_leg_elevation_deg + ELEVATION_MARGIN_DEG,
    )
    out = []
    for _ in range(max_draws):
        if len(out) == n:
            break
        q = rng.uniform(design.q_min, design.q_max, 3)
        try:
            pose = forward(inner, q)
        except UnreachablePose:
            continue
        if condition_numbers(inner, pose, q)[0] > MAX_CANDIDATE_CONDITION:
            continue
        try:
            for g in robust:
                forward(g, q)
        except UnreachablePose:
            continue
        out.append(q)
    if len(out) < n:
        raise UnreachablePose(f"only {len(out)} of {n} random commanded q are reachable ({tag})")
    return np.array(out)


def joint_frame_sensitivity(model, th: np.ndarray, cols: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(n, 6, len(cols)) d (centroid P mm, rotation rad) of the spherical-joint
    triangle / d theta[cols].

    The pose a user gets from the calibrated model at commanded q, in a frame
    that needs no gauge: the centroid of the three joint centres S_i and the
    least-squares rotation of the triangle (what Kabsch of the true triangle to
    the model's gives; prs_mocap.calibration.validation.joint_pose_errors).  The
    platform pose follows from the implicit function theorem on the six
    constraints g(pose, theta) = 0, d xi / d theta = -(dg/dxi)^-1 dg/dtheta, and
    dS_i = dp + dw x (R b_i) + R db_i.  Marker columns are zero.
    """
    geom = model.geometry(th)
    poses = [forward(geom, qq, check=False) for qq in q]
    R = np.array([p.R for p in poses])
    p = np.array([p.p for p in poses])
    n, K = len(q), len(cols)
    dg = np.zeros((n, 6, K))
    db = np.zeros((3, 3, K))  # d b_i / d theta (platform frame)
    for j, k in enumerate(cols):
        k = int(k)
        if k >= N_KIN:
            continue
        leg, off = divmod(k, KIN_PER_LEG)
        if off >= B_:
            db[leg, off - B_, j] = 1.0
        h = 1e-6 if off in (3, 4, 5, 6) else 1e-4
        tp, tm = th.copy(), th.copy()
        tp[k] += h
        tm[k] -= h
        dg[:, :, j] = (model.frames(tp, R, p, q)[1] - model.frames(tm, R, p, q)[1]) / (2 * h)
    dgx = np.empty((n, 6, 6))
    for a in range(6):
        h = 1e-4 if a < 3 else 1e-6
        xi = np.zeros(6)
        xi[a] = h
        gp = model.frames(th, *model.perturb_pose(R, p, xi), q)[1]
        gm = model.frames(th, *model.perturb_pose(R, p, -xi), q)[1]
        dgx[:, :, a] = (gp - gm) / (2 * h)
    dxi = -np.linalg.solve(dgx, dg)  # (n, 6, K): dp, dw
    b = geom.joints_platform
    Rb = np.einsum("nab,ib->nia", R, b)  # (n, 3, 3) R b_i
    # dS_i = dp + dw x Rb_i + R db_i   -> (n, 3 legs, 3, K)
    dS = (
        dxi[:, None, :3]
        - np.cross(Rb[..., None], dxi[:, None, 3:], axis=2)
        + np.einsum("nab,ibk->niak", R, db)
    )
    r = Rb - Rb.mean(axis=1, keepdims=True)  # joints about their centroid
    dP = dS.mean(axis=1)
    d = dS - dP[:, None]
    M = np.eye(3) * (r**2).sum(axis=(1, 2))[:, None, None] - np.einsum("nia,nib->nab", r, r)
    w = np.linalg.solve(M, np.cross(r[..., None], d, axis=2).sum(axis=1))
    return np.concatenate([dP, w], axis=1)


# ---------------------------------------------------------------- prediction


@dataclass
class Prediction:
    """Predicted SE per quantity, observability, weak directions, and the plan's size."""

    se: dict[str, float]  # quantity -> predicted SE (mm or deg)
    observability: dict[str, float]
    weak: list[dict]
    n_captures: int
    marker_sigma_mm: float  # RMS per coordinate of the modelled marker noise
    marker_views: float  # mean cameras per marker
    unseen_fraction: float  # markers seen by fewer than 2 cameras
    se_markers: dict[str, float] | None = None  # the same without the cameras' own uncertainty

    def to_json(self) -> dict:
        return {
            "predicted_se": self.se,
            "units": {k: UNITS[k] for k in self.se},
            "predicted_se_markers_only": self.se_markers,
            "observability": self.observability,
            "weakly_identified": self.weak,
            "n_captures": self.n_captures,
            "marker_precision": {
                "sigma_per_coordinate_rms_mm": self.marker_sigma_mm,
                "mean_views": self.marker_views,
                "unseen_fraction": self.unseen_fraction,
            },
        }


def covariance(F: np.ndarray) -> np.ndarray:
    """Inverse of an information matrix by the SVD (pseudo-inverse on exactly zero singular
    values)."""
    U, s, Vt = np.linalg.svd(F)
    keep = s > s[0] * 1e-14
    return (Vt[keep].T / s[keep]) @ Vt[keep]


def camera_cov_term(cov: np.ndarray, M: np.ndarray, cov_cam: np.ndarray) -> np.ndarray:
    """The covariance the cameras add to the free parameters: cov M C_cam M^T cov, with
    M = sum over captures of J_c^T (W S)_c (calibration/camera_term.py, in information form:
    dz/dc = -cov M)."""
    B = cov @ M
    return B @ cov_cam @ B.T


def se_of(cov: np.ndarray, rows: dict[str, np.ndarray]) -> dict[str, float]:
    return {
        q: float(np.sqrt(max(np.einsum("ij,jk,ik->", H, cov, H), 0.0))) for q, H in rows.items()
    }


def weak_directions(J: np.ndarray, names: list[str], n: int = 3, top: int = 4) -> list[dict]:
    """The n weakest directions of the column-scaled J: singular value relative to the largest,
    and the parameters with the largest components of the right singular vector."""
    nrm = np.linalg.norm(J, axis=0)
    nrm[nrm == 0] = 1.0
    _, s, Vt = np.linalg.svd(J / nrm, full_matrices=False)
    out = []
    for k in range(1, n + 1):
        v = Vt[-k]
        order = np.argsort(-np.abs(v))[:top]
        out.append(
            {
                "relative_singular_value": float(s[-k] / s[0]),
                "parameters": [{"name": names[j], "component": float(v[j])} for j in order],
            }
        )
    return out


def predict(setup: Setup, captures: list[Capture]) -> Prediction:
    """Predicted SE of every quantity of QUANTITIES and the pose, for the calibration captures
    given."""
    cal = [c for c in captures if c.kind != "validation"]
    q = np.array([c.q for c in cal])
    Jc, prob = setup.capture_jacobians(q)
    J = Jc.reshape(-1, Jc.shape[-1])
    J = J[np.any(J != 0, axis=1)]
    cov = covariance(J.T @ J)
    rows = setup.quantity_rows(prob)
    se_markers = se_of(cov, rows)
    full = setup.problem(q)
    if setup.camera_term:
        # an error common to all captures: it does not shrink with more captures (a floor)
        WS = setup.capture_camera_sensitivities(q)
        M = np.einsum("cri,crk->ik", Jc, WS)
        cov = cov + camera_cov_term(cov, M, setup.common_covariance())
    nrm = np.linalg.norm(J, axis=0)
    nrm[nrm == 0] = 1.0
    s = np.linalg.svd(J / nrm, compute_uv=False)
    obs = {
        "condition": float(s[0] / s[-1]) if s[-1] > 0 else float("inf"),
        "O1": float(np.exp(np.mean(np.log(np.maximum(s, 1e-300)))) / np.sqrt(J.shape[0])),
        "O3": float(s[-1] / s[0]),
        "n_parameters": int(J.shape[1]),
        "n_observations": int(J.shape[0]),
    }
    names = [prob.model.names()[k] for k in prob.free]
    # the modelled marker precision, for the report
    info = np.einsum("cmba,cmbd->cmad", full.W, full.W)
    seen = np.linalg.det(info) > 0
    cov_m = np.linalg.inv(info[seen])
    sig = float(np.sqrt(np.mean(np.trace(cov_m, axis1=1, axis2=2) / 3)))
    X, nrm_w = setup.design_markers(full)
    _, views = marker_information(
        setup.scene, setup.cams, X, nrm_w, setup.sigma_sys_px, setup.clearances(full.q, X)
    )
    return Prediction(
        se_of(cov, rows),
        obs,
        weak_directions(J, names),
        len(cal),
        sig,
        float(views.mean()),
        float(1 - seen.mean()),
        se_markers if setup.camera_term else None,
    )
