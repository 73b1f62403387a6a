"""Maximum-likelihood identification of the as-built 3-PRS from raw marker coordinates.

One Levenberg-Marquardt fit (scipy.optimize.least_squares, method 'lm',
x_scale='jac') over every observed marker coordinate of every Phase I/II
capture.  The model (prs_mocap.calibration.model) is the as-built kinematics - per leg
rail origin and direction, revolute axis direction, leg length, platform
joint, actuator zero offset - plus each marker's position in its body frame.
Inputs are the COMMANDED q of each capture; the platform pose comes from
prs_mocap.rig.kinematics.forward (warm-started from the previous evaluation), the
marker positions from the body frames of prs_mocap.rig.bodies.

Residuals are whitened by the Cholesky factor of each marker's covariance
when given (r = L^-1 (x_obs - x_pred), cov = L L^T), else unweighted.

Jacobian: the pose is an implicit function of the parameters through the six
constraints g(pose, theta) = 0 (plane and length per leg), so
d pose/d theta = -(dg/d pose)^-1 dg/d theta (implicit function theorem); the
explicit partials of predictions and constraints are central differences of
the vectorised model (no kinematics inside), marker-position columns are
analytic (the body rotation).

Gauge: the exact redundancies are fixed in prs_mocap.calibration.model; then the rank
of the column-scaled Jacobian at the start is checked by QR with column
pivoting and any further unidentifiable columns are fixed too (reported in
"fixed_parameters").

Outputs: the parameter keys derived from the fitted Geometry by
prs_mocap.rig.truth.truth_parameters (exactly as the truth is derived), standard errors
from s^2 (J^T J)^-1 propagated to those keys by the Jacobian of the
parameter -> key map, observability indices of the plan (condition number of
the column-scaled J and Borm & Menq's O1 = (sigma_1 ... sigma_m)^(1/m) / sqrt(n)).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from scipy.optimize import least_squares

from prs_mocap.common.geometry import kabsch
from prs_mocap.rig.geometry import Geometry
from prs_mocap.rig.kinematics import Pose, UnreachablePose, forward
from prs_mocap.rig.truth import truth_parameters

from prs_mocap.calibration.camera_term import (
    CameraTerm,
    camera_parameter_covariance,
    sensitivity_array,
)
from prs_mocap.calibration.geometric import GeometricEstimate, geometric_estimates
from prs_mocap.calibration.ml_result import (
    KeyCovariance,
    MLCameraTerm,
    MLModel,
    MLParameters,
    Observability,
)
from prs_mocap.calibration.model import KIN_PER_LEG, N_KIN, MarkerLayout, Model, build_model
from prs_mocap.calibration.observations import Observations, body_of
from prs_mocap.calibration.plan_checks import Plan, check_plan

KEYS = ("s_p", "s_r", "A", "S", "l", "r_p", "alpha_deg", "beta_deg", "q_offset")
SHAPES = {
    "s_p": (3, 3),
    "s_r": (3, 3),
    "A": (3, 3),
    "S": (3, 3),
    "l": (3,),
    "r_p": (),
    "alpha_deg": (),
    "beta_deg": (),
    "q_offset": (3,),
}
MODEL_BODIES = ("platform",) + tuple(f"{b}{i}" for i in (1, 2, 3) for b in ("leg", "carriage"))


def flatten_params(d: dict) -> np.ndarray:
    """Parameters dict -> flat vector in KEYS order (q_offset taken from d['q_offset'] or
    as_built)."""
    out = []
    for k in KEYS:
        v = d.get(k, d.get("as_built", {}).get(k)) if k == "q_offset" else d[k]
        out.append(np.ravel(np.asarray(v, dtype=float)))
    return np.concatenate(out)


def unflatten_params(v: np.ndarray) -> dict:
    out, s = {}, 0
    for k in KEYS:
        n = int(np.prod(SHAPES[k])) if SHAPES[k] else 1
        x = np.asarray(v[s : s + n])
        out[k] = float(x[0]) if not SHAPES[k] else x.reshape(SHAPES[k]).tolist()
        s += n
    return out


def key_names() -> list[str]:
    names = []
    for k in KEYS:
        sh = SHAPES[k]
        if not sh:
            names.append(k)
        elif len(sh) == 1:
            names += [f"{k}[{i}]" for i in range(sh[0])]
        else:
            names += [f"{k}[{i}].{'xyz'[j]}" for i in range(sh[0]) for j in range(sh[1])]
    return names


def geometry_keys(geom: Geometry) -> np.ndarray:
    """Flat parameter keys (+ q_offset) of a geometry, via prs_mocap.rig.truth.truth_parameters."""
    return flatten_params(truth_parameters(geom))


# ---------------------------------------------------------------- the problem


@dataclass
class Problem:
    """Observation arrays and the whitened residual / Jacobian of the model."""

    model: Model
    q: np.ndarray  # (C, 3) commanded
    X: np.ndarray  # (C, M, 3) observed (nan where missing)
    mask: np.ndarray  # (C, M) observed
    W: np.ndarray  # (C, M, 3, 3) whitening (L^-1), identity when unweighted
    th0: np.ndarray  # full parameter vector (fixed entries live here)
    free: np.ndarray  # indices of the free parameters
    capture_ids: list[str] = field(default_factory=list)
    poses: list[Pose] | None = None

    def full(self, z: np.ndarray) -> np.ndarray:
        th = self.th0.copy()
        th[self.free] = z
        return th

    def solve_poses(self, th: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = th.tobytes()
        if self.poses is not None and getattr(self, "_pose_key", None) == key:
            return self._pose_arrays
        geom = self.model.geometry(th)
        out = []
        for k, q in enumerate(self.q):
            init = None if self.poses is None else self.poses[k]
            try:
                pose = forward(geom, q, initial=init, check=False)
            except UnreachablePose:
                pose = forward(geom, q, check=False)  # level start; raises if truly unreachable
            out.append(pose)
        self.poses = out
        self._pose_key = key
        self._pose_arrays = (np.array([p.R for p in out]), np.array([p.p for p in out]))
        return self._pose_arrays

    def residuals_full(self, th: np.ndarray) -> np.ndarray:
        R, p = self.solve_poses(th)
        Xp, _, _ = self.model.predict(th, R, p, self.q)
        d = np.einsum("cmab,cmb->cma", self.W, self.X - Xp)
        return d[self.mask].ravel()

    def residuals(self, z: np.ndarray) -> np.ndarray:
        try:
            return self.residuals_full(self.full(z))
        except UnreachablePose:
            self.poses = None
            return np.full(int(self.mask.sum()) * 3, 1e6)

    def jacobian_full(self, th: np.ndarray, cols: np.ndarray | None = None) -> np.ndarray:
        """Whitened d residual / d theta[cols] (rows as residuals), at the poses of th."""
        m = self.model
        cols = self.free if cols is None else cols
        R, p = self.solve_poses(th)
        C, M = self.mask.shape
        X0, g0, fr = m.predict(th, R, p, self.q)
        kin = [int(k) for k in cols if k < N_KIN]
        J = np.zeros((C, M, 3, len(cols)))
        pos = {int(k): j for j, k in enumerate(cols)}
        if kin:
            dX = np.empty((C, M, 3, len(kin)))
            dg = np.empty((C, 6, len(kin)))
            for j, k in enumerate(kin):
                h = 1e-6 if (k % KIN_PER_LEG) in (3, 4, 5, 6) else 1e-4
                tp, tm = th.copy(), th.copy()
                tp[k] += h
                tm[k] -= h
                Xp, gp, _ = m.predict(tp, R, p, self.q)
                Xm, gm, _ = m.predict(tm, R, p, self.q)
                dX[..., j] = (Xp - Xm) / (2 * h)
                dg[..., j] = (gp - gm) / (2 * h)
            dXx = np.empty((C, M, 3, 6))
            dgx = np.empty((C, 6, 6))
            for a in range(6):
                h = 1e-4 if a < 3 else 1e-6
                xi = np.zeros(6)
                xi[a] = h
                Rp_, pp_ = m.perturb_pose(R, p, xi)
                Rm_, pm_ = m.perturb_pose(R, p, -xi)
                Xp, gp, _ = m.predict(th, Rp_, pp_, self.q)
                Xm, gm, _ = m.predict(th, Rm_, pm_, self.q)
                dXx[..., a] = (Xp - Xm) / (2 * h)
                dgx[..., a] = (gp - gm) / (2 * h)
            dxi = -np.linalg.solve(dgx, dg)  # (C, 6, K)
            Jk = dX + np.einsum("cmaj,cjk->cmak", dXx, dxi)
            for j, k in enumerate(kin):
                J[..., pos[k]] = Jk[..., j]
        for k in cols:
            k = int(k)
            if k < N_KIN:
                continue
            n, a = divmod(k - N_KIN, 3)
            Rb, _ = fr[m.layout.bodies[n]]
            J[:, n, :, pos[k]] = Rb[:, :, a]
        Jw = -np.einsum("cmab,cmbk->cmak", self.W, J)
        return Jw[self.mask].reshape(-1, len(cols))

    def jacobian(self, z: np.ndarray) -> np.ndarray:
        return self.jacobian_full(self.full(z))


# ---------------------------------------------------------------- set-up


def _layout(obs: Observations, captures: list[str]) -> MarkerLayout:
    labs = set()
    for c in captures:
        labs |= {lab for lab in obs.markers[c] if body_of(lab) in MODEL_BODIES}
    labs = sorted(labs, key=lambda s: (MODEL_BODIES.index(body_of(s)), int(s.rsplit(".", 1)[1])))
    return MarkerLayout(labs, [body_of(s) for s in labs])


def _arrays(obs: Observations, captures: list[str], layout: MarkerLayout):
    C, M = len(captures), len(layout.labels)
    X = np.full((C, M, 3), np.nan)
    mask = np.zeros((C, M), bool)
    W = np.broadcast_to(np.eye(3), (C, M, 3, 3)).copy()
    weighted = obs.cov is not None
    for k, c in enumerate(captures):
        mk = obs.markers[c]
        cv = (obs.cov or {}).get(c, {})
        for n, lab in enumerate(layout.labels):
            if lab in mk:
                X[k, n] = mk[lab]
                mask[k, n] = True
                if weighted:
                    if lab not in cv:
                        raise ValueError(
                            f"capture {c}: marker {lab} has no covariance while others do"
                        )
                    W[k, n] = np.linalg.inv(np.linalg.cholesky(cv[lab]))
    return X, mask, W, weighted


def start_geometry(est: GeometricEstimate, design: Geometry) -> Geometry:
    """Start geometry (mm) from the geometric estimates (gauge: platform frame by Kabsch to the
    design)."""
    from dataclasses import replace
    from prs_mocap.calibration.model import tangent_basis

    S = est.S
    Rp, tp = kabsch(design.joints_platform, S)
    b = (S - tp) @ Rp  # platform-frame joints, consistent with S
    legs = []
    for i, (g, leg_d) in enumerate(zip(est.legs, design.legs)):
        a_home = g.axis_point_ref + (g.carriage_home - g.carriage_ref)
        c_home = a_home + ((S[i] - a_home) @ g.s_r) * g.s_r  # foot of the perpendicular from S_i
        sp_d = leg_d.rail_dir / np.linalg.norm(leg_d.rail_dir)
        e = tangent_basis(sp_d)
        # o_design + u e1 + v e2 + (q_home + delta) s_p = c_home   (origin along design s_p: gauge)
        M = np.column_stack([e[0], e[1], g.s_p])
        u, v, t = np.linalg.solve(M, c_home - leg_d.rail_origin)
        legs.append(
            replace(
                leg_d,
                rail_origin=leg_d.rail_origin + u * e[0] + v * e[1],
                rail_dir=g.s_p,
                axis_dir=g.s_r,
                leg_length=float(np.linalg.norm(S[i] - c_home)),
                joint_platform=b[i],
                q_offset=float(t - g.q_home),
            )
        )
    return replace(design, legs=tuple(legs))


def _init_markers(prob: Problem, th: np.ndarray) -> np.ndarray:
    """Marker body-frame positions: mean over captures of the observed markers mapped into the start
    frames."""
    m = prob.model
    R, p = prob.solve_poses(th)
    fr, _ = m.frames(th, R, p, prob.q)
    th = th.copy()
    for n, body in enumerate(m.layout.bodies):
        Rb, ob = fr[body]
        ok = prob.mask[:, n]
        loc = np.einsum("cba,cb->ca", Rb[ok], prob.X[ok, n] - ob[ok])
        th[N_KIN + 3 * n : N_KIN + 3 * n + 3] = loc.mean(axis=0)
    return th


def _rank_fix(prob: Problem, names: list[str], tol: float = 1e-9) -> list[str]:
    """QR with column pivoting of the column-scaled Jacobian: fix columns beyond the numerical
    rank."""
    J = prob.jacobian(prob.th0[prob.free])
    nrm = np.linalg.norm(J, axis=0)
    nrm[nrm == 0] = 1.0
    # pivoted QR of the small triangular factor (same pivots as on J, far cheaper)
    R0 = np.linalg.qr(J / nrm, mode="r")
    _, Rq, piv = scipy.linalg.qr(R0, pivoting=True)
    d = np.abs(np.diag(Rq))
    rank = int((d > tol * d[0]).sum())
    if rank == len(prob.free):
        return []
    drop = prob.free[piv[rank:]]
    prob.free = np.array(sorted(set(prob.free.tolist()) - set(drop.tolist())))
    return [names[k] for k in drop]


def observability(J: np.ndarray) -> dict:
    """Condition number of the column-scaled J and O1 = (prod sigma)^(1/m) / sqrt(n)
    (Borm & Menq)."""
    nrm = np.linalg.norm(J, axis=0)
    nrm[nrm == 0] = 1.0
    s = np.linalg.svd(J / nrm, compute_uv=False)
    return {
        "condition": float(s[0] / s[-1]) if s[-1] > 0 else float("inf"),
        "O1": float(np.exp(np.mean(np.log(np.maximum(s, 1e-300)))) / np.sqrt(J.shape[0])),
        "sigma_min": float(s[-1]),
        "sigma_max": float(s[0]),
    }


def key_jacobian(model: Model, th: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """d flat parameter keys / d theta[cols] by central differences (kinematic columns only)."""
    G = np.zeros((len(key_names()), len(cols)))
    for j, k in enumerate(cols):
        k = int(k)
        if k >= N_KIN:
            continue
        h = 1e-6 if (k % KIN_PER_LEG) in (3, 4, 5, 6) else 1e-4
        tp, tm = th.copy(), th.copy()
        tp[k] += h
        tm[k] -= h
        G[:, j] = (geometry_keys(model.geometry(tp)) - geometry_keys(model.geometry(tm))) / (2 * h)
    return G


@dataclass
class MLResult:
    """The ML identification: its parameters (MLParameters, the parameters_ml.json
    content), the fitted geometry, the marker templates {body: {label: body-frame
    position (3,) mm}}, the full parameter vector, the key covariance (K, K) and the
    problem it was solved on."""

    params: MLParameters
    geometry: Geometry
    templates: dict[str, dict[str, np.ndarray]]  # body -> label -> local mm
    theta: np.ndarray
    key_cov: np.ndarray
    problem: Problem


def setup_problem(
    obs: Observations, plan: Plan, design: Geometry, start: Geometry | None = None
) -> tuple[Problem, list[str]]:
    """The ML problem at its start values (geometric estimates unless ``start`` is given)."""
    captures = [c.id for c in plan.calibration_captures]
    layout = _layout(obs, captures)
    if start is None:
        start = start_geometry(geometric_estimates(obs, plan), design)
    model, th = build_model(design, layout, start)
    X, mask, W, _ = _arrays(obs, captures, layout)
    fixed = set(model.gauge_fixed())
    free = np.array([k for k in range(model.n_params) if k not in fixed])
    prob = Problem(
        model, np.array([c.q for c in plan.calibration_captures]), X, mask, W, th, free, captures
    )
    prob.th0 = _init_markers(prob, th)
    return prob, model.names()


@dataclass
class _Fit:
    """The solved problem: the full parameter vector at the minimum, the whitened
    residuals' Jacobian J (n, m free) there, s^2 = r^T r / (n - m), the parameter
    names and those the rank check fixed, and the solver's counts."""

    prob: Problem
    names: list[str]
    extra_fixed: list[str]
    th: np.ndarray
    J: np.ndarray
    s2: float
    nfev: int
    status: int


def _plan_and_start(
    obs: Observations, schedule, design: Geometry, plan: Plan | None, start: Geometry | None
) -> tuple[Plan, Geometry | None]:
    """The plan (checked from the schedule when not given) and the start geometry: a plan
    without Phase I (e.g. planned general poses only) starts from the design geometry."""
    phases = any(c.kind == "phase1" for c in schedule) or not any(
        c.kind == "general" for c in schedule
    )
    plan = plan or check_plan(
        schedule, obs, {"platform": 3, "leg": 3, "carriage": 1}, phases=phases
    )
    if start is None and not plan.phase1:
        start = design
    return plan, start


def _solve(
    obs: Observations, plan: Plan, design: Geometry, start: Geometry | None, max_nfev: int
) -> _Fit:
    """Levenberg-Marquardt from the start values, after the rank check."""
    prob, names = setup_problem(obs, plan, design, start)
    extra_fixed = _rank_fix(prob, names)
    sol = least_squares(
        prob.residuals,
        prob.th0[prob.free],
        jac=prob.jacobian,
        method="lm",
        x_scale="jac",
        max_nfev=max_nfev,
        xtol=1e-12,
        ftol=1e-12,
        gtol=1e-12,
    )
    th = prob.full(sol.x)
    r = prob.residuals_full(th)
    J = prob.jacobian_full(th)
    n, mfree = J.shape
    dof = max(n - mfree, 1)
    s2 = float(r @ r / dof)
    return _Fit(prob, names, extra_fixed, th, J, s2, int(sol.nfev), int(sol.status))


def _key_covariances(
    fit: _Fit, obs: Observations, camera_term: "CameraTerm | None"
) -> tuple[np.ndarray, np.ndarray, MLCameraTerm | None]:
    """Covariance (K, K) of the flat keys: the markers' term s^2 G (J^T J)^-1 G^T, plus
    the cameras' (and the view biases') when ``camera_term`` is given; the markers'
    term alone; and what the camera term was."""
    prob, J = fit.prob, fit.J
    # covariance of the free parameters: s^2 (J^T J)^-1 via the SVD (J is full rank
    # after the rank fix)
    U, sv, Vt = np.linalg.svd(J, full_matrices=False)
    cov = fit.s2 * (Vt.T / sv**2) @ Vt
    G = key_jacobian(prob.model, fit.th, prob.free)
    key_cov = G @ cov @ G.T
    if camera_term is None:
        return key_cov, key_cov, None
    S = sensitivity_array(camera_term, obs, prob.capture_ids, prob.model.layout.labels, prob.mask)
    C_common = camera_term.parameter_covariance(len(prob.model.layout.labels))
    cov_cam = camera_parameter_covariance(J, prob.W, prob.mask, S, C_common)
    info = MLCameraTerm(
        list(camera_term.covariance.names),
        camera_term.covariance.frame,
        camera_term.covariance.sigma_px,
        camera_term.view_bias_px,
    )
    return key_cov + G @ cov_cam @ G.T, key_cov, info


def _marker_fit(fit: _Fit) -> tuple[np.ndarray, float]:
    """The markers' body-frame positions (M, 3) mm and the RMS (mm) of the raw
    (unwhitened) marker residuals."""
    prob, th = fit.prob, fit.th
    R, p = prob.solve_poses(th)
    Xp, _, _ = prob.model.predict(th, R, p, prob.q)
    raw = (prob.X - Xp)[prob.mask]
    M = th[N_KIN:].reshape(-1, 3)
    return M, float(np.sqrt(np.mean(np.sum(raw**2, axis=1))))


def _standard_errors(key_cov: np.ndarray) -> dict:
    return unflatten_params(np.sqrt(np.maximum(np.diag(key_cov), 0.0)))


def _parameters(
    fit: _Fit, geom: Geometry, M: np.ndarray, rms_mm: float, covs: tuple, weighted: bool
) -> MLParameters:
    """The MLParameters of a fit: covs = _key_covariances(...)."""
    key_cov, key_cov_markers, cam_info = covs
    prob = fit.prob
    params = truth_parameters(geom)
    as_built = params.pop("as_built")
    obsv = observability(fit.J)
    labels = prob.model.layout.labels
    model = MLModel(
        rail_origin=as_built["rail_origin"],
        rail_dir=[l.rail_dir.tolist() for l in geom.legs],
        axis_dir=[l.axis_dir.tolist() for l in geom.legs],
        leg_length=as_built["leg_length"],
        joint_platform=as_built["joint_platform"],
        markers={lab: loc.tolist() for lab, loc in zip(labels, M)},
    )
    n, mfree = fit.J.shape
    return MLParameters(
        **params,
        q_offset=as_built["q_offset"],
        standard_errors=_standard_errors(key_cov),
        covariance=KeyCovariance(key_names(), key_cov),
        standard_errors_markers=_standard_errors(key_cov_markers),
        camera_term=cam_info,
        observability=Observability(obsv["condition"], obsv["O1"]),
        rank=int(mfree),
        n_parameters=int(prob.model.n_params),
        n_observations=int(n),
        fixed_parameters=[fit.names[k] for k in prob.model.gauge_fixed()] + fit.extra_fixed,
        rank_deficient_fixed=fit.extra_fixed,
        residual_rms_mm=rms_mm,
        s2=fit.s2,
        weighted=weighted,
        nfev=fit.nfev,
        status=fit.status,
        model=model,
    )


def calibrate_ml(
    obs: Observations,
    schedule,
    design: Geometry,
    plan: Plan | None = None,
    start: Geometry | None = None,
    max_nfev: int = 200,
    camera_term: "CameraTerm | None" = None,
) -> MLResult:
    """Maximum-likelihood fit; ``start`` overrides the geometric start geometry (Monte
    Carlo warm start).

    ``camera_term``: the calibrated cameras and their covariance; when given, the
    covariance (and the standard errors) also carry the cameras' own uncertainty and
    the markers' view biases (term.view_bias_px), common to all captures
    (calibration/camera_term.py); MLParameters.standard_errors_markers keeps the
    markers-only figure."""
    plan, start = _plan_and_start(obs, schedule, design, plan, start)
    fit = _solve(obs, plan, design, start, max_nfev)
    covs = _key_covariances(fit, obs, camera_term)
    geom = fit.prob.model.geometry(fit.th)
    M, rms_mm = _marker_fit(fit)
    templates: dict[str, dict[str, np.ndarray]] = {}
    for lab, body, loc in zip(fit.prob.model.layout.labels, fit.prob.model.layout.bodies, M):
        templates.setdefault(body, {})[lab] = loc.copy()
    params = _parameters(fit, geom, M, rms_mm, covs, obs.cov is not None)
    return MLResult(params, geom, templates, fit.th, covs[0], fit.prob)


def cramer_rao(
    design: Geometry,
    truth: Geometry,
    truth_local: dict[str, np.ndarray],
    plan: Plan,
    sigma: float,
    labels: list[str] | None = None,
) -> np.ndarray:
    """Cramer-Rao bound: sqrt diag of G (J^T Sigma^-1 J)^-1 G^T at the truth (flat keys, KEYS
    order).

    truth_local: {label: body-frame position} of the true markers; isotropic sigma (mm).
    """
    labs = [l for l in (labels or truth_local) if body_of(l) in MODEL_BODIES]
    labs = sorted(labs, key=lambda s: (MODEL_BODIES.index(body_of(s)), int(s.rsplit(".", 1)[1])))
    layout = MarkerLayout(labs, [body_of(s) for s in labs])
    model, th = build_model(design, layout, truth)
    for n, lab in enumerate(labs):
        th[N_KIN + 3 * n : N_KIN + 3 * n + 3] = truth_local[lab]
    caps = plan.calibration_captures
    C, M = len(caps), len(labs)
    W = np.broadcast_to(np.eye(3) / sigma, (C, M, 3, 3)).copy()
    fixed = set(model.gauge_fixed())
    free = np.array([k for k in range(model.n_params) if k not in fixed])
    prob = Problem(
        model,
        np.array([c.q for c in caps]),
        np.zeros((C, M, 3)),
        np.ones((C, M), bool),
        W,
        th,
        free,
    )
    J = prob.jacobian_full(th)
    U, sv, Vt = np.linalg.svd(J, full_matrices=False)
    cov = (Vt.T / sv**2) @ Vt
    G = key_jacobian(model, th, free)
    return np.sqrt(np.maximum(np.diag(G @ cov @ G.T), 0.0))
