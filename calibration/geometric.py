"""Robust geometric estimators: lines, rigid fits, screw axes, closest points.

These are the least-squares counterparts of the paper's constructions and
the starting values for the maximum-likelihood fit:

- :func:`fit_line`: SVD line fit of one or more marker tracks (prismatic axes).
- :func:`screw_axis`: the fixed rotation axis (point, unit direction) of a set
  of rigid displacements about one axis (revolute axes, Phase II platform lines).
- :func:`geometric_estimates`: all of it on a calibration plan.

Rigid fits (``kabsch``) and the point nearest to lines (``closest_point_lines``,
the Phase II triangle vertices) are in :mod:`prs_mocap.common.geometry`.
Units: mm, radians; everything in the world (base) frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prs_mocap.common.geometry import closest_point_lines, kabsch, rotation_angle
from prs_mocap.rig.truth import axis_point_on_xz, canonical_axis

from prs_mocap.calibration.observations import Observations
from prs_mocap.calibration.plan_checks import Plan


def fit_line(tracks: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Common direction of parallel point tracks: (centroid of all points, unit direction).

    tracks: list of (n_k, 3) arrays (one per marker, same motion); each is
    centred on its own mean so that markers at different offsets share one
    direction (the first right-singular vector of the stacked centred points).
    """
    centred = np.vstack([t - t.mean(axis=0) for t in tracks])
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    return np.vstack(tracks).mean(axis=0), vt[0]


def screw_axis(motions: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Fixed axis (point, unit direction) of rigid motions x -> R_k x + t_k about one axis.

    Direction: the unit s minimising sum |(R_k - I) s|^2 (smallest right
    singular vector of the stacked R_k - I), sign by the convention of rig/truth.py (y >= 0).
    Point: least squares of (I - R_k) x = t_k, the component along s removed
    by adding the row s^T x = 0 (the point of the axis nearest the origin).
    """
    M = np.vstack([R - np.eye(3) for R, _ in motions])
    _, _, vt = np.linalg.svd(M)
    s = canonical_axis(vt[-1])
    A = np.vstack([np.eye(3) - R for R, _ in motions] + [s[None, :]])
    b = np.concatenate([t for _, t in motions] + [np.zeros(1)])
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    return x, s


@dataclass
class LegEstimate:
    """Geometric estimates for one leg (world frame, mm).

    s_p: unit prismatic direction (increasing q); s_r: unit revolute axis
    (sign as rig/truth.py); axis_point_ref: a point of the revolute axis with the
    carriage at the reference capture (phase1.1); carriage_ref / carriage_home:
    carriage marker centroids at phase1.1 and at the Phase II hold position.
    """

    s_p: np.ndarray
    s_r: np.ndarray
    axis_point_ref: np.ndarray
    carriage_ref: np.ndarray
    carriage_home: np.ndarray
    q_ref: float
    q_home: float
    travel_per_q: float


@dataclass
class GeometricEstimate:
    legs: list[LegEstimate]
    S: np.ndarray  # (3, 3) spherical joint centres at home, mm
    session_lines: list[tuple[np.ndarray, np.ndarray]]  # Phase II platform axes (point, dir)


def _carriage_centroids(obs: Observations, caps, i: int) -> np.ndarray:
    return np.array([obs.body_points(c.id, f"carriage{i + 1}").mean(axis=0) for c in caps])


def _common(obs: Observations, caps, body: str) -> list[str]:
    """Labels of ``body`` observed in every capture of ``caps``."""
    sets = [set(obs.labels(c.id, body)) for c in caps]
    return sorted(set.intersection(*sets), key=lambda s: int(s.rsplit(".", 1)[1]))


def geometric_estimates(obs: Observations, plan: Plan) -> GeometricEstimate:
    """Prismatic axes, revolute axes and spherical joint centres by least squares over all
    captures."""
    caps = plan.calibration_captures
    ref = plan.phase1[0]
    legs = []
    for i in range(3):
        body_c, body_l = f"carriage{i + 1}", f"leg{i + 1}"
        labs_c = _common(obs, caps, body_c)
        tracks = [np.array([obs.markers[c.id][lab] for c in caps]) for lab in labs_c]
        _, s_p = fit_line(tracks)
        cents = _carriage_centroids(obs, caps, i)
        q = np.array([c.q[i] for c in caps])
        disp = (cents - cents.mean(axis=0)) @ s_p
        slope = np.polyfit(q, disp, 1)[0]
        if slope < 0:
            s_p, slope = -s_p, -slope
        # revolute axis: leg markers in the (translating) carriage frame, relative to the reference
        labs_l = _common(obs, caps, body_l)
        c_ref = obs.body_points(ref.id, body_c, labs_c).mean(axis=0)
        L_ref = obs.body_points(ref.id, body_l, labs_l)
        motions = []
        for c, cent in zip(caps, cents):
            if c.id == ref.id:
                continue
            Lk = obs.body_points(c.id, body_l, labs_l) - (cent - c_ref)
            R, t = kabsch(L_ref, Lk)
            if rotation_angle(R) > 1e-6:
                motions.append((R, t))
        point, s_r = screw_axis(motions)
        home_caps = [c for l in (1, 2, 3) if l != i + 1 for c in plan.phase2[l]]
        legs.append(
            LegEstimate(
                s_p=s_p,
                s_r=s_r,
                axis_point_ref=point,
                carriage_ref=c_ref,
                carriage_home=_carriage_centroids(obs, home_caps, i).mean(axis=0),
                q_ref=float(ref.q[i]),
                q_home=float(np.mean([c.q[i] for c in home_caps])),
                travel_per_q=float(slope),
            )
        )
    lines = []
    for l in (1, 2, 3):
        s = plan.phase2[l]
        labs = _common(obs, s, "platform")
        E0 = obs.body_points(s[0].id, "platform", labs)
        motions = [kabsch(E0, obs.body_points(c.id, "platform", labs)) for c in s[1:]]
        lines.append(screw_axis(motions))
    S = np.empty((3, 3))
    for i in range(3):
        others = [l for l in range(3) if l != i]  # sessions where leg i is stationary
        S[i] = closest_point_lines(
            np.array([lines[l][0] for l in others]), np.array([lines[l][1] for l in others])
        )
    return GeometricEstimate(legs, S, lines)


def geometric_parameters(est: GeometricEstimate) -> dict:
    """The parameter keys from geometric estimates (the paper's Phase III, least-squares inputs)."""
    from prs_mocap.calibration.paper import phase3

    A, l_axis_home = [], []
    for leg in est.legs:
        A.append(axis_point_on_xz(leg.axis_point_ref, leg.s_r))
        l_axis_home.append(leg.axis_point_ref + (leg.carriage_home - leg.carriage_ref))
    return phase3([g.s_p for g in est.legs], [g.s_r for g in est.legs], A, est.S, l_axis_home)
