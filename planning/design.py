"""Design a capture plan that meets per-parameter targets with the fewest captures.

Greedy sequential design on the Fisher information of planning/prediction.py:

- candidates: seeded commanded q spread over the travel cube (all carriages
  moving independently, so the platform tilts), kept only inside the
  workspace and singularity margins of the design model
  (prs_mocap.rig.kinematics.check_pose), plus Phase I-style (equal q) and Phase
  II-style (one leg moving) poses;
- the plan starts from the smallest paper-style core the ML start values
  need (calibration/geometric.py: Phase I with 3 captures, 3 per Phase II
  session), then adds, one at a time, the candidate that most reduces
  sum_q (var_q / target_q^2)^p (p = ``POWER``): a weighted A-optimal step,
  with weights re-set each step to the gradient of that sum, so the
  worst-identified quantity leads (rank-3M Woodbury update of the covariance);
- it stops as soon as every quantity's predicted SE is within its target, or
  at the capture budget.  When the budget is reached first, the plan's size
  that would meet the targets is estimated by the 1/sqrt(N) scaling of the
  worst ratio.

The camera calibration's own uncertainty and the markers' view biases
(ReconConfig.view_bias_px) are part of every predicted SE (experiment.py):
errors common to all captures, so a floor more captures cannot lower: a
quantity whose common share leaves the captures no room is left out of the
greedy's choice.  So the planner first sizes the wand wave ([wand] frames; the
wand's part of the camera variance falls as 1 / frames, the L-frame's does not)
to leave the captures at least half of every target's variance, up to
MAX_WAND_FRAMES, then plans the captures.

Leg marker counts are a design choice too: the planner tries each count in
``leg_options`` (the seeded layout of rig/markers.py, glued on the leg's upper
side between 0.15 and 0.75 of its length) and keeps the one needing the
fewest captures (then the fewest markers).  Units: mm, deg.
"""

from __future__ import annotations

import dataclasses as dc
from dataclasses import dataclass

import numpy as np

from prs_mocap.common.errors import UsageError
from prs_mocap.rig.geometry import Geometry
from prs_mocap.rig.scene import Scene
from prs_mocap.rig.schedules import Capture, phase2_travel

from prs_mocap.planning.prediction import (
    SE_FRACTION,
    Setup,
    camera_cov_term,
    candidate_q,
    covariance,
    expand_targets,
    robust_geometries,
    se_of,
)

POWER = 4.0
N_CANDIDATES = 300
MAX_WAND_FRAMES = 5000  # prs_mocap.rig.scene [wand] frames limit: a long Vicon wave
CAMERA_SHARE = 0.5  # of a quantity's target variance the camera calibration may take


def core_captures(scene: Scene, design: Geometry) -> list[Capture]:
    """The smallest paper-style core: Phase I at q_min, mid, q_max; each Phase II session at lo,
    mid, hi."""
    caps = [
        Capture(f"phase1.{k + 1}", "phase1", np.full(3, v))
        for k, v in enumerate(np.linspace(design.q_min, design.q_max, 3))
    ]
    for leg in range(3):
        lo, hi = phase2_travel(design, leg, scene.schedule.phase2_margin_mm)
        for k, v in enumerate(np.linspace(lo, hi, 3)):
            q = np.full(3, design.q_home)
            q[leg] = v
            caps.append(Capture(f"phase2.{leg + 1}.{k + 1}", "phase2", q, session=leg + 1))
    return caps


def candidates(scene: Scene, design: Geometry, n: int = N_CANDIDATES) -> np.ndarray:
    """(n + extras, 3) candidate commanded q: random over the workspace, Phase I- and Phase II-style
    lines."""
    rnd = candidate_q(design, n, "candidates", scene.seed, robust=robust_geometries(scene))
    line = [np.full(3, v) for v in np.linspace(design.q_min, design.q_max, 9)]
    for leg in range(3):
        lo, hi = phase2_travel(design, leg, scene.schedule.phase2_margin_mm)
        for v in np.linspace(lo, hi, 9):
            q = np.full(3, design.q_home)
            q[leg] = v
            line.append(q)
    return np.vstack([rnd, np.array(line)])


def validation_captures(scene: Scene, design: Geometry, n: int) -> list[Capture]:
    """n validation poses spread over the workspace, drawn as the candidates are: inside the
    tilt, elevation and conditioning margins of the design and reached by the hypothetical
    builds of the scene's tolerances (robust_geometries), so the builds of the spec reach
    them too.  Ids validation.1..n."""
    q = candidate_q(design, n, "validation", scene.seed, robust=robust_geometries(scene))
    return [Capture(f"validation.{k + 1}", "validation", v) for k, v in enumerate(q)]


@dataclass
class DesignResult:
    captures: list[Capture]  # the plan's calibration captures (core + selected)
    leg_markers: int
    se: dict[str, float]  # predicted SE of the plan
    targets: dict[str, float]  # SE targets (limit x SE_FRACTION)
    met: bool
    unmet: list[str]
    needed_captures: int  # = len(captures) when met, else the 1/sqrt(N) estimate
    history: list[tuple[int, float]]  # (captures, worst SE / target)
    options: dict[int, dict]  # leg markers -> {"captures", "met", "worst"}
    wand_frames: int = 0  # the wand wave the plan needs ([wand] frames)
    camera_share: dict[str, float] = dc.field(
        default_factory=dict
    )  # common-term variance / target^2
    bias_fraction: dict[str, float] = dc.field(
        default_factory=dict
    )  # the view biases' fraction of it


def _greedy(
    setup: Setup,
    core: list[Capture],
    cand: np.ndarray,
    targets: dict[str, float],
    max_captures: int,
) -> tuple[list[int], dict[str, float], list[tuple[int, float]], dict[str, float]]:
    """Indices of the candidates added to the core, the final SE, the worst-ratio history,
    the share of each quantity's variance (ratio to target^2) of what all captures share
    (the camera calibration's own uncertainty and the markers' view biases), and the view
    biases' fraction of that common variance.

    The predicted SE includes the camera calibration's own term (experiment.py
    camera_cov_term), a floor that more captures hardly lower: the greedy stops
    when the worst quantity's camera share alone exceeds its target (more captures
    cannot help; a longer wand wave can, see :func:`design`)."""
    qcore = np.array([c.q for c in core])
    Jcore, prob = setup.capture_jacobians(qcore)
    Jc, _ = setup.capture_jacobians(cand)
    rows = setup.quantity_rows(prob)
    names = list(targets)
    H = {q: rows[q] / targets[q] for q in names}  # variance in units of target^2
    F = np.einsum("cri,crj->ij", Jcore, Jcore)
    cov = covariance(F)
    if setup.camera_term:
        Ccam = setup.common_covariance()
        M = np.einsum("cri,crk->ik", Jcore, setup.capture_camera_sensitivities(qcore))
        Mc = np.einsum("cri,crk->cik", Jc, setup.capture_camera_sensitivities(cand))
    chosen: list[int] = []
    avail = np.ones(len(cand), bool)
    history = []

    def ratios(cv):
        return np.array([np.einsum("ij,jk,ik->", H[q], cv, H[q]) for q in names])

    def floor(cv):
        return ratios(camera_cov_term(cv, M, Ccam)) if setup.camera_term else np.zeros(len(names))

    def open_ratios(cv, n: int):
        # quantities the cameras keep above target cannot be met by captures: those whose
        # camera share alone is above it, or leaves so little room that the captures'
        # share (falling as 1 / captures) would need more than the budget; they neither
        # steer the choice nor hold the loop (reported camera-limited)
        fl, m = floor(cv), ratios(cv)
        need = n * m / np.maximum(1.0 - fl, 1e-9)  # captures to meet it (m falls as 1/n)
        # shut: the cameras alone are above the target, or they are what puts it out of the
        # budget (without them the budget would do); a quantity the budget cannot meet even
        # without the cameras stays open, so the budget is spent on it
        shut = (fl > 1.0) | ((m + fl > 1.0) & (need > max_captures) & (n * m <= max_captures))
        return np.where(shut, 0.0, m + fl), np.where(shut, np.maximum(fl, 1.0 + 1e-9), fl)

    r, fl = open_ratios(cov, len(core))
    history.append((len(core), float(np.sqrt(max(r.max(), fl.max())))))
    while len(core) + len(chosen) < max_captures and r.max() > 1.0:
        w = POWER * np.maximum(r, 1e-12) ** (POWER - 1)
        Q = sum(wi * H[q].T @ H[q] for wi, q in zip(w, names))
        A = Jc[avail] @ cov  # (N, m, P)
        S = np.eye(Jc.shape[1]) + A @ np.transpose(Jc[avail], (0, 2, 1))
        T = A @ Q @ np.transpose(A, (0, 2, 1))
        gain = np.trace(np.linalg.solve(S, T), axis1=1, axis2=2)
        k = int(np.flatnonzero(avail)[np.argmax(gain)])
        a = Jc[k] @ cov
        cov = cov - a.T @ np.linalg.solve(np.eye(len(a)) + a @ Jc[k].T, a)
        cov = (cov + cov.T) / 2
        if setup.camera_term:
            M = M + Mc[k]
        chosen.append(k)
        avail[k] = False
        r, fl = open_ratios(cov, len(core) + len(chosen))
        history.append((len(core) + len(chosen), float(np.sqrt(max(r.max(), fl.max())))))
    total = cov + camera_cov_term(cov, M, Ccam) if setup.camera_term else cov
    se = se_of(total, {q: rows[q] for q in names})
    frac = np.zeros(len(names))
    if setup.camera_term:  # the view biases' fraction of the common variance
        raw = floor(cov)
        frac = ratios(camera_cov_term(cov, M, setup.common_covariance(cameras=False))) / np.maximum(
            raw, 1e-300
        )
    # the common share; above 1 also where it leaves the captures too little room in the budget
    return chosen, se, history, dict(zip(names, map(float, fl))), dict(zip(names, map(float, frac)))


def _camera_se(setup: Setup, Jcore: np.ndarray, WS: np.ndarray, rows: dict) -> dict[str, float]:
    cov = covariance(np.einsum("cri,crj->ij", Jcore, Jcore))
    M = np.einsum("cri,crk->ik", Jcore, WS)
    return se_of(camera_cov_term(cov, M, setup.common_covariance()), rows)


def wand_frames_for(setup: Setup, core: list[Capture], targets: dict[str, float]) -> int:
    """The wand wave the plan needs: the scene's, or longer where the camera calibration's
    share of a quantity's variance (at the core plan; it hardly depends on the plan: an
    error common to all captures) is above CAMERA_SHARE of its target^2 (the rest is left
    to the captures).  That share is a + b / frames: the wand wave's part falls with its
    frames, the L-frame's (the world frame) does not; a and b from the predictions at the
    scene's frames and at 4x.  Whole hundreds, at most MAX_WAND_FRAMES; a quantity whose
    L-frame part alone is above the share does not ask for frames it cannot use (it is
    reported camera-limited)."""
    n0 = setup.scene.wand.frames
    if not setup.camera_term:
        return n0
    q = np.array([c.q for c in core])
    Jcore, prob = setup.capture_jacobians(q)
    rows = setup.quantity_rows(prob)
    v0 = {
        k: v**2
        for k, v in _camera_se(setup, Jcore, setup.capture_camera_sensitivities(q), rows).items()
    }
    if all(v0[k] <= CAMERA_SHARE * targets[k] ** 2 for k in targets):
        return n0
    sc4 = dc.replace(setup.scene, wand=dc.replace(setup.scene.wand, frames=4 * n0))
    s4 = dc.replace(setup, scene=sc4, _camera_cov=None)
    v4 = {
        k: v**2 for k, v in _camera_se(s4, Jcore, s4.capture_camera_sensitivities(q), rows).items()
    }
    need = n0
    for k in targets:
        room = CAMERA_SHARE * targets[k] ** 2
        if v0[k] <= room:
            continue
        a = max((4 * v4[k] - v0[k]) / 3, 0.0)  # the part frames cannot lower
        b = max(v0[k] - a, 0.0) * n0
        # frames are asked only where they can make room within MAX_WAND_FRAMES (the view
        # biases and the L-frame are in a: a quantity they fill is not helped by frames)
        if a < room and b / (room - a) <= MAX_WAND_FRAMES:
            need = max(need, b / (room - a))
    return int(min(np.ceil(need / 100.0) * 100, MAX_WAND_FRAMES))


def design(
    scene: Scene,
    limits: dict[str, float],
    max_captures: int = 200,
    leg_options: tuple[int, ...] = (3, 4, 5),
    n_candidates: int = N_CANDIDATES,
) -> DesignResult:
    """The plan meeting SE <= SE_FRACTION x limit for every quantity with the fewest captures."""
    targets = {q: v * SE_FRACTION for q, v in expand_targets(limits).items()}
    best: DesignResult | None = None
    options: dict[int, dict] = {}
    base = Setup.from_scene(scene)
    core = core_captures(scene, base.design)
    cand = candidates(
        scene, base.design, n_candidates
    )  # commanded q: the same for every marker layout
    for n_leg in leg_options:
        sc = dc.replace(scene, markers=dc.replace(scene.markers, leg=n_leg))
        try:
            setup = Setup.from_scene(sc)
        except ValueError as e:  # the layout cannot place that many markers
            options[n_leg] = {"error": str(e)}
            continue
        frames = wand_frames_for(setup, core, targets)
        if frames != sc.wand.frames:
            sc = dc.replace(sc, wand=dc.replace(sc.wand, frames=frames))
            setup = Setup.from_scene(sc)
        chosen, se, hist, share, bias = _greedy(setup, core, cand, targets, max_captures)
        ratio = {q: se[q] / targets[q] for q in targets}
        caps = core + [
            Capture(f"general.{j + 1}", "general", cand[k]) for j, k in enumerate(chosen)
        ]
        worst = max(ratio.values())
        met = worst <= 1.0
        # captures needed for the quantities captures can meet (camera-limited ones cannot)
        worst_open = max([ratio[q] for q in ratio if share.get(q, 0.0) <= 1.0] or [0.0])
        needed = len(caps) if worst_open <= 1.0 else int(np.ceil(len(caps) * worst_open**2))
        res = DesignResult(
            caps,
            n_leg,
            se,
            targets,
            met,
            sorted(q for q in ratio if ratio[q] > 1.0),
            needed,
            hist,
            options,
            sc.wand.frames,
            share,
            bias,
        )
        options[n_leg] = {
            "captures": len(caps),
            "met": met,
            "worst_se_over_target": worst,
            "needed_captures": needed,
            "wand_frames": sc.wand.frames,
            "camera_limited": sorted(q for q in share if share[q] > 1.0),
            "view_bias_fraction": {q: round(v, 3) for q, v in bias.items()},
        }
        key = (not met, needed, sc.wand.frames, n_leg)
        if best is None or key < (
            not best.met,
            best.needed_captures,
            best.wand_frames,
            best.leg_markers,
        ):
            best = res
    if best is None:
        raise UsageError(
            f"no leg marker count of {list(leg_options)} can be placed: "
            + "; ".join(v["error"] for v in options.values())
        )
    best.options = options
    return best
