"""Label unlabelled 3D points into rigid bodies from marker templates.

templates: {body: {label: xyz in the body frame (mm)}}. A body's pairwise
inter-marker distances are invariant, so candidate point sets are found by
distance signatures (tolerance dist_tol_mm), then rigidly fitted (Kabsch) with
an RMS residual gate (fit_tol_mm). Priors {label: xyz_world (mm)} (nominal model
or the previous capture) break symmetries and identify 2-marker bodies; a
candidate whose points lie further than prior_radius_mm from their priors is
refused. Bodies with 3+ markers may be matched with one marker missing only
when priors support it. Each point gets at most one label; a point that fits
nothing stays unlabelled.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from typing import Mapping

import numpy as np

from prs_mocap.common.geometry import kabsch

__all__ = ["LabelConfig", "LabelResult", "label_points"]


@dataclass
class LabelConfig:
    dist_tol_mm: float = 2.0
    fit_tol_mm: float = 1.0
    prior_radius_mm: float = 50.0
    prior_weight: float = 1.0
    ambiguity_margin: float = 0.5

    @classmethod
    def for_placement(cls, sigma_mm: float) -> "LabelConfig":
        """Tolerances for markers glued within sigma_mm (per axis) of their designed spot:
        a distance between two of them is off by N(0, 2 sigma^2), so the distance gate
        widens by 5 sigma (3.5 of its sigma); a 3-marker rigid fit's RMS is ~0.6 sigma,
        so the fit gate by 3 sigma.  sigma 0 gives the defaults (render noise only)."""
        base = cls()
        return cls(
            dist_tol_mm=base.dist_tol_mm + 5.0 * sigma_mm,
            fit_tol_mm=base.fit_tol_mm + 3.0 * sigma_mm,
        )


@dataclass
class LabelResult:
    """labels: {label: point index}; unlabelled: point indices; bodies:
    {body: {"rms_mm", "n"}}; warnings."""

    labels: dict
    unlabelled: list
    bodies: dict
    warnings: list


def _prior_gates(P: np.ndarray, templates, priors: dict, cfg: LabelConfig):
    """Distance of every point to each template marker's prior (pdist {label: (M,)}),
    the points inside its gate (pnear {label: (M,) bool}) and their indices (near_idx)."""
    plabels = [lb for tmpl in templates.values() for lb in tmpl if lb in priors]
    if plabels and len(P):
        PR = np.array([priors[lb] for lb in plabels], float).reshape(-1, 3)
        pd = np.sqrt(((P[None] - PR[:, None]) ** 2).sum(-1))  # (L,M)
        pdist = dict(zip(plabels, pd))
        pnear = dict(zip(plabels, pd <= cfg.prior_radius_mm))
    else:
        pdist, pnear = {}, {}
    near_idx = {lb: np.flatnonzero(m).tolist() for lb, m in pnear.items()}
    return pdist, pnear, near_idx


def _signature_tuples(
    lsub: list[str],
    Dt: list[list[float]],
    D: np.ndarray,
    Dl: list[list[float]],
    near_idx: dict,
    pnear: dict,
    tol: float,
) -> list[list[int]]:
    """Ordered point tuples whose pairwise distances match the template's (Dt) within
    tol, each point inside its marker's prior gate: the first pair, then extended
    marker by marker."""
    everyone = np.ones(len(D), bool)
    k = len(lsub)
    if lsub[0] in near_idx and lsub[1] in near_idx:
        d01 = Dt[0][1]
        tuples = [
            [a, b]
            for a in near_idx[lsub[0]]
            for b in near_idx[lsub[1]]
            if a != b and abs(Dl[a][b] - d01) < tol
        ]
    else:
        m0 = np.flatnonzero(pnear.get(lsub[0], everyone))
        sig = np.abs(D[m0] - Dt[0][1]) < tol
        sig &= pnear.get(lsub[1], everyone)[None, :]
        sig[np.arange(m0.size), m0] = False
        a_, b_ = np.nonzero(sig)
        tuples = [[a, b] for a, b in zip(m0[a_].tolist(), b_.tolist())]
    for j in range(2, k):
        ext = []
        if lsub[j] in near_idx:
            cj = near_idx[lsub[j]]
            for tup in tuples:
                ext += [
                    tup + [c]
                    for c in cj
                    if c not in tup
                    and all(abs(Dl[pi][c] - Dt[q][j]) < tol for q, pi in enumerate(tup))
                ]
        else:
            for tup in tuples:
                okc = pnear.get(lsub[j], everyone).copy()
                for q, pi in enumerate(tup):
                    okc &= np.abs(D[pi] - Dt[q][j]) < tol
                okc[tup] = False
                ext += [tup + [c] for c in np.flatnonzero(okc).tolist()]
        tuples = ext
    return tuples


def _scored(
    tuples: list[list[int]],
    Ts: np.ndarray,
    P: np.ndarray,
    Dl,
    d01: float,
    lsub: list[str],
    body: str,
    pdist: dict,
    cfg: LabelConfig,
) -> list[tuple]:
    """(n_markers, score, body, {label: idx}, rms) of the tuples that pass the rigid-fit
    gate (3+ markers; 2 markers: half the distance mismatch); score = rms / fit_tol
    plus the prior penalty."""
    k = len(lsub)
    out = []
    for tup in tuples:
        if k >= 3:
            R, t = kabsch(Ts, P[tup])
            rms = float(np.sqrt(((Ts @ R.T + t - P[tup]) ** 2).sum(1).mean()))
            if rms > cfg.fit_tol_mm:
                continue
        else:
            rms = abs(Dl[tup[0]][tup[1]] - d01) / 2
        pen = 0.0
        for lb, pi in zip(lsub, tup):
            dd = pdist.get(lb)
            if dd is not None:
                pen += (float(dd[pi]) / cfg.prior_radius_mm) ** 2
        score = rms / cfg.fit_tol_mm + cfg.prior_weight * pen / k
        out.append((k, score, body, {lb: int(pi) for lb, pi in zip(lsub, tup)}, rms))
    return out


def _assign(
    cands: list[tuple],
    M: int,
    templates,
    priors: dict,
    cfg: LabelConfig,
    warnings: list[str],
    suspect: np.ndarray | None = None,
):
    """Greedy assignment, most markers, then fewest suspect points, then best score
    first, one assignment per body and point; a body whose best assignment has an
    equally good mirror (and no prior) stays unlabelled.  Returns ({label: point},
    used (M,) bool, bodies)."""
    bad = np.zeros(M, bool) if suspect is None else np.asarray(suspect, bool)
    cands.sort(key=lambda c: (-c[0], int(sum(bad[p] for p in c[3].values())), c[1]))
    used = np.zeros(M, bool)
    done_bodies: set[str] = set()
    out: dict[str, int] = {}
    bodies: dict[str, dict] = {}
    for i, (k, score, body, asg, rms) in enumerate(cands):
        if body in done_bodies or any(used[p] for p in asg.values()):
            continue
        # ambiguity: another assignment of the same point set to this body scoring as well
        pset = set(asg.values())
        rivals = [
            c
            for c in cands[i + 1 :]
            if c[2] == body
            and c[0] == k
            and set(c[3].values()) == pset
            and c[3] != asg
            and c[1] - score < cfg.ambiguity_margin
        ]
        if rivals and not any(l in priors for l in asg):
            warnings.append(
                f"body {body!r}: symmetric template, labels ambiguous without priors; "
                f"left unlabelled"
            )
            done_bodies.add(body)
            continue
        done_bodies.add(body)
        for lb, p in asg.items():
            out[lb] = p
            used[p] = True
        bodies[body] = {"rms_mm": rms, "n": k}
    for body in templates:
        if body not in bodies:
            warnings.append(f"body {body!r}: not found")
    return out, used, bodies


def label_points(
    points: np.ndarray,
    templates: Mapping[str, Mapping[str, np.ndarray]],
    priors: Mapping[str, np.ndarray] | None = None,
    cfg: LabelConfig | None = None,
    suspect: np.ndarray | None = None,
) -> LabelResult:
    """Label points (M,3) mm. Returns LabelResult (indices into points).

    suspect (M,) bool: points whose views disagree (a mismatched or partly hidden
    view the reconstruction could not drop); a body takes a candidate without them
    over one with them, whatever the scores: a two-marker body's fit is one distance,
    which a point millimetres off along an epipolar line can match as well.

    Candidates are pruned by the prior gate before any distance test: a
    template marker with a prior can only be matched by the points within
    prior_radius_mm of it (the same candidates survive as with the gate applied
    last), then extended marker by marker along the template's distance
    signature (_signature_tuples), and only the surviving tuples are rigidly
    fitted and scored (_scored) before the greedy assignment (_assign).
    """
    cfg = cfg or LabelConfig()
    P = np.asarray(points, float).reshape(-1, 3)
    M = len(P)
    priors = {k: np.asarray(v, float) for k, v in (priors or {}).items()}
    D = np.sqrt(((P[:, None] - P[None]) ** 2).sum(-1)) if M else np.zeros((0, 0))
    cands = []  # (n_markers, score, body, {label: idx}, rms)
    warnings: list[str] = []
    pdist, pnear, near_idx = _prior_gates(P, templates, priors, cfg)
    Dl = D.tolist()
    for body, tmpl in templates.items():
        labels = list(tmpl)
        T = np.array([tmpl[l] for l in labels], float)
        n = len(labels)
        sizes = [n] + ([n - 1] if n >= 3 else [])
        Dfull = np.sqrt(((T[:, None] - T[None]) ** 2).sum(-1)).tolist()
        for k in sizes:
            if k < 2 or M < k:
                continue
            for sub in combinations(range(n), k):
                need_prior = k == 2 or k < n
                if need_prior and not all(labels[s] in priors for s in sub):
                    continue
                sl = list(sub)
                Dt = [[Dfull[i][j] for j in sl] for i in sl]
                lsub = [labels[s] for s in sub]
                tuples = _signature_tuples(lsub, Dt, D, Dl, near_idx, pnear, cfg.dist_tol_mm)
                if tuples:
                    cands += _scored(tuples, T[sl], P, Dl, Dt[0][1], lsub, body, pdist, cfg)
    out, used, bodies = _assign(cands, M, templates, priors, cfg, warnings, suspect)
    return LabelResult(out, [int(i) for i in np.flatnonzero(~used)], bodies, warnings)
