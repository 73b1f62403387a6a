"""Design a capture plan that meets per-parameter targets with the fewest captures.

Greedy sequential design on the Fisher information of calibration/experiment.py:

- candidates: seeded commanded q spread over the travel cube (all carriages
  moving independently, so the platform tilts), kept only inside the
  workspace and singularity margins of the design model
  (rig.kinematics.check_pose), plus Phase I-style (equal q) and Phase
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

Leg marker counts are a design choice too: the planner tries each count in
``leg_options`` (the seeded layout of rig/markers.py, glued on the leg's upper
side between 0.15 and 0.75 of its length) and keeps the one needing the
fewest captures (then the fewest markers).  Units: mm, deg.
"""
from __future__ import annotations

import dataclasses as dc
from dataclasses import dataclass

import numpy as np

from common.errors import UsageError
from rig.geometry import Geometry
from rig.scene import Scene
from rig.schedules import Capture, phase2_travel

from .experiment import SE_FRACTION, Setup, candidate_q, covariance, expand_targets, robust_geometries, se_of

POWER = 4.0
N_CANDIDATES = 300


def core_captures(scene: Scene, design: Geometry) -> list[Capture]:
    """The smallest paper-style core: Phase I at q_min, mid, q_max; each Phase II session at lo, mid, hi."""
    caps = [Capture(f"phase1.{k + 1}", "phase1", np.full(3, v))
            for k, v in enumerate(np.linspace(design.q_min, design.q_max, 3))]
    for leg in range(3):
        lo, hi = phase2_travel(design, leg, scene.schedule.phase2_margin_mm)
        for k, v in enumerate(np.linspace(lo, hi, 3)):
            q = np.full(3, design.q_home)
            q[leg] = v
            caps.append(Capture(f"phase2.{leg + 1}.{k + 1}", "phase2", q, session=leg + 1))
    return caps


def candidates(scene: Scene, design: Geometry, n: int = N_CANDIDATES) -> np.ndarray:
    """(n + extras, 3) candidate commanded q: random over the workspace, Phase I- and Phase II-style lines."""
    rnd = candidate_q(design, n, "candidates", scene.seed, robust=robust_geometries(scene))
    line = [np.full(3, v) for v in np.linspace(design.q_min, design.q_max, 9)]
    for leg in range(3):
        lo, hi = phase2_travel(design, leg, scene.schedule.phase2_margin_mm)
        for v in np.linspace(lo, hi, 9):
            q = np.full(3, design.q_home)
            q[leg] = v
            line.append(q)
    return np.vstack([rnd, np.array(line)])


@dataclass
class DesignResult:
    captures: list[Capture]                  # the plan's calibration captures (core + selected)
    leg_markers: int
    se: dict[str, float]                     # predicted SE of the plan
    targets: dict[str, float]                # SE targets (limit x SE_FRACTION)
    met: bool
    unmet: list[str]
    needed_captures: int                     # = len(captures) when met, else the 1/sqrt(N) estimate
    history: list[tuple[int, float]]         # (captures, worst SE / target)
    options: dict[int, dict]                 # leg markers -> {"captures", "met", "worst"}


def _greedy(setup: Setup, core: list[Capture], cand: np.ndarray, targets: dict[str, float],
            max_captures: int) -> tuple[list[int], dict[str, float], list[tuple[int, float]]]:
    """Indices of the candidates added to the core, the final SE, and the worst-ratio history."""
    qcore = np.array([c.q for c in core])
    Jcore, prob = setup.capture_jacobians(qcore)
    Jc, _ = setup.capture_jacobians(cand)
    rows = setup.quantity_rows(prob)
    names = list(targets)
    H = {q: rows[q] / targets[q] for q in names}             # variance in units of target^2
    F = np.einsum("cri,crj->ij", Jcore, Jcore)
    cov = covariance(F)
    chosen: list[int] = []
    avail = np.ones(len(cand), bool)
    history = []

    def ratios(cv):
        return np.array([np.einsum("ij,jk,ik->", H[q], cv, H[q]) for q in names])

    r = ratios(cov)
    history.append((len(core), float(np.sqrt(r.max()))))
    while len(core) + len(chosen) < max_captures and r.max() > 1.0:
        w = POWER * np.maximum(r, 1e-12) ** (POWER - 1)
        Q = sum(wi * H[q].T @ H[q] for wi, q in zip(w, names))
        A = Jc[avail] @ cov                                    # (N, m, P)
        S = np.eye(Jc.shape[1]) + A @ np.transpose(Jc[avail], (0, 2, 1))
        T = A @ Q @ np.transpose(A, (0, 2, 1))
        gain = np.trace(np.linalg.solve(S, T), axis1=1, axis2=2)
        k = int(np.flatnonzero(avail)[np.argmax(gain)])
        a = Jc[k] @ cov
        cov = cov - a.T @ np.linalg.solve(np.eye(len(a)) + a @ Jc[k].T, a)
        cov = (cov + cov.T) / 2
        chosen.append(k)
        avail[k] = False
        r = ratios(cov)
        history.append((len(core) + len(chosen), float(np.sqrt(r.max()))))
    se = se_of(cov, {q: rows[q] for q in names})
    return chosen, se, history


def design(scene: Scene, limits: dict[str, float], max_captures: int = 200,
           leg_options: tuple[int, ...] = (3, 4), n_candidates: int = N_CANDIDATES) -> DesignResult:
    """The plan meeting SE <= SE_FRACTION x limit for every quantity with the fewest captures."""
    targets = {q: v * SE_FRACTION for q, v in expand_targets(limits).items()}
    best: DesignResult | None = None
    options: dict[int, dict] = {}
    base = Setup.from_scene(scene)
    core = core_captures(scene, base.design)
    cand = candidates(scene, base.design, n_candidates)   # commanded q: the same for every marker layout
    for n_leg in leg_options:
        sc = dc.replace(scene, markers=dc.replace(scene.markers, leg=n_leg))
        try:
            setup = Setup.from_scene(sc)
        except ValueError as e:                 # the layout cannot place that many markers
            options[n_leg] = {"error": str(e)}
            continue
        chosen, se, hist = _greedy(setup, core, cand, targets, max_captures)
        caps = core + [Capture(f"general.{j + 1}", "general", cand[k]) for j, k in enumerate(chosen)]
        ratio = {q: se[q] / targets[q] for q in targets}
        worst = max(ratio.values())
        met = worst <= 1.0
        needed = len(caps) if met else int(np.ceil(len(caps) * worst ** 2))
        res = DesignResult(caps, n_leg, se, targets, met, sorted(q for q in ratio if ratio[q] > 1.0),
                           needed, hist, options)
        options[n_leg] = {"captures": len(caps), "met": met, "worst_se_over_target": worst,
                          "needed_captures": needed}
        key = (not met, needed, n_leg)
        if best is None or key < (not best.met, best.needed_captures, best.leg_markers):
            best = res
    if best is None:
        raise UsageError(f"no leg marker count of {list(leg_options)} can be placed: "
                         + "; ".join(v["error"] for v in options.values()))
    best.options = options
    return best
