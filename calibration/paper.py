"""Phases I-III of van Driel & Carretero (2009), eq. 1-18, as published.

Every marker of a body is used (the paper's marker index j): each equation is
evaluated per marker and the results averaged over markers j (and over
captures k where the paper averages or leaves k free).  Where the printed
text is ambiguous or inconsistent with the conventions (docs/architecture.md) the
interpretation is stated at the equation.  Units: mm, world (base) frame.

Phase I (captures phase1.1..n, all carriages together, q increasing with k):

- eq. 1-2  p_{j,k} = C_{j,k+1} - C_{j,k};  s_p = mean_{j,k} p/|p|, then
  normalised (the mean of noisy unit vectors is not unit).  Each p is signed
  by the commanded q step so that s_p points toward increasing q.
- eq. 3 (printed garbled: "L_k - (C_k - C_{k+2}) - L_{k+1}(C_{k+1} - C_{k+2})").
  Interpreted as the text around it says: leg markers translated by the
  carriage displacement relative to a reference capture, here k = 1,
      L'_{j,k} = L_{j,k} - (Cbar_k - Cbar_1),  Cbar_k = mean_j C_{j,k},
  so that the leg markers describe a pure rotation about the revolute axis
  held at its k = 1 position; the chord vectors are
      v_{j,k} = L'_{j,k+1} - L'_{j,k},  k = 1..n-1.
- eq. 4  s_r = mean_{j,k} (v_k x v_{k+1}) / |v_k x v_{k+1}| over the n-2
  consecutive chord pairs (printed "1/(n-1) sum_{k=1}^{n-1}" would need a chord
  v_n that does not exist).  Each cross product is given the convention's sign
  (y >= 0) before averaging, so no terms cancel; the mean is normalised.
- eq. 5-7  perpendicular-bisector planes of consecutive chords intersected
  with the xz-plane give A_{j,k}; averaged over j and k.  Because the leg
  markers were translated to the k = 1 carriage position, A is the axis point
  at the Phase I reference capture k = 1.  If an axis is (nearly)
  parallel to the xz-plane the xz row is replaced by s_r^T x = 0 (the point
  closest to the origin), as the convention defines A then.

Phase II (sessions l = 1..3, leg l moves, the other two hold at q_home):

- eq. 9-12  The platform markers of session l rotate about the line through
  the two stationary spherical joints; its direction and a point come from
  eq. 4-7 applied to the platform markers (no carriage translation: the line
  is fixed in the world).  The three lines form a triangle whose vertices are
  the S_i: S_i lies on the lines of the two sessions in which leg i is
  stationary.  Eq. 11 gives k_l only as a magnitude (sign-ambiguous, and the
  lines of noisy data do not meet), so S_i is computed properly as the
  midpoint of the common perpendicular of those two lines.  The stationary
  legs sit at q_home throughout, so S is at the home pose (Phase II hold).

Phase III:

- eq. 13-14  P = mean S_i;  r_p = |P - S_i| (a magnitude; averaged over i).
- eq. 15-16  l_i = |(S_i - A_i') x s_r,i| where A_i' is A_i moved by the
  measured carriage displacement (carriage marker centroid, Phase II hold
  position minus Phase I k = 1): A is at the k = 1 carriage position while S
  is at home, and Table 1's A and l are only consistent that way.
- eq. 17-18  alpha, beta as directed angles about +z from s_p1 to s_p3 and
  from s_p1 to s_p2 in [0, 360) (the convention; arccos alone cannot give 240 deg).
"""

from __future__ import annotations

import numpy as np

from prs_mocap.common.geometry import closest_point_lines
from prs_mocap.rig.truth import canonical_axis, directed_angle_deg

from prs_mocap.calibration.observations import Observations
from prs_mocap.calibration.plan_checks import Plan, check_plan

E_Y = np.array([0.0, 1.0, 0.0])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def prismatic_axis(C: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """Eq. 1-2.  C: (J, n, 3) carriage markers over captures; dq: (n-1,) commanded steps."""
    p = np.diff(C, axis=1) * np.sign(dq)[None, :, None]  # (J, n-1, 3)
    return _unit(_unit(p).reshape(-1, 3).mean(axis=0))


def rotation_axis(L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 4-7 for markers L (J, n, 3) rotating about one fixed axis: (A on the xz-plane,
    unit s_r)."""
    v = np.diff(L, axis=1)  # (J, n-1, 3) chords
    P = 0.5 * (L[:, 1:] + L[:, :-1])  # eq. 5 chord midpoints
    cr = np.cross(v[:, :-1], v[:, 1:]).reshape(-1, 3)  # eq. 4, n-2 per marker
    cr = np.array([canonical_axis(c) for c in cr])
    s_r = _unit(cr.mean(axis=0))
    last = E_Y if abs(s_r[1]) > 1e-6 else s_r  # xz-plane, or closest to origin
    A = []
    for j in range(L.shape[0]):
        for k in range(L.shape[1] - 2):
            M = np.vstack([v[j, k], v[j, k + 1], last])
            rhs = np.array([v[j, k] @ P[j, k], v[j, k + 1] @ P[j, k + 1], 0.0])
            A.append(np.linalg.solve(M, rhs))  # eq. 7
    return np.mean(A, axis=0), canonical_axis(s_r)


def phase3(s_p, s_r, A, S, axis_points_home) -> dict:
    """Eq. 13-18 -> the parameter dict.  axis_points_home[i]: a point of axis i at home."""
    S = np.asarray(S, dtype=float)
    s_p = [np.asarray(v, dtype=float) for v in s_p]
    s_r = [np.asarray(v, dtype=float) for v in s_r]
    P = S.mean(axis=0)  # eq. 13
    r_p = float(np.linalg.norm(S - P, axis=1).mean())  # eq. 14 as a magnitude
    l = [
        float(np.linalg.norm(np.cross(S[i] - axis_points_home[i], s_r[i]))) for i in range(3)
    ]  # eq. 15-16

    def z(v):
        return (np.asarray(v, dtype=float) + 0.0).tolist()  # no -0.0 in files

    return {
        "s_p": [z(v) for v in s_p],
        "s_r": [z(v) for v in s_r],
        "A": [z(a) for a in A],
        "S": [z(v) for v in S],
        "l": l,
        "r_p": r_p,
        "alpha_deg": directed_angle_deg(s_p[0], s_p[2]),  # eq. 17
        "beta_deg": directed_angle_deg(s_p[0], s_p[1]),  # eq. 18
    }


def _track(obs: Observations, caps, body: str) -> np.ndarray:
    """(J, n, 3) positions of the markers of ``body`` seen in every capture of ``caps``."""
    labs = sorted(
        set.intersection(*[set(obs.labels(c.id, body)) for c in caps]),
        key=lambda s: int(s.rsplit(".", 1)[1]),
    )
    return np.array([[obs.markers[c.id][lab] for c in caps] for lab in labs])


def calibrate_paper(obs: Observations, schedule, plan: Plan | None = None) -> dict:
    """Phases I-III on the observations; returns the parameter dict plus a "details" extra."""
    plan = plan or check_plan(schedule, obs)
    p1 = plan.phase1
    dq = np.diff(np.array([c.q for c in p1]), axis=0)  # (n-1, 3)
    s_p, s_r, A, A_home, disp = [], [], [], [], []
    for i in range(3):
        C = _track(obs, p1, f"carriage{i + 1}")
        L = _track(obs, p1, f"leg{i + 1}")
        s_p.append(prismatic_axis(C, dq[:, i]))
        Cbar = C.mean(axis=0)  # (n, 3)
        Lt = L - (Cbar - Cbar[0])[None]  # eq. 3 (interpreted)
        a, s = rotation_axis(Lt)
        A.append(a)
        s_r.append(s)
        home = [c for l in (1, 2, 3) if l != i + 1 for c in plan.phase2[l]]
        c_home = _track(obs, home, f"carriage{i + 1}").mean(axis=(0, 1))
        d = c_home - Cbar[0]
        disp.append(d)
        A_home.append(a + d)
    lines = []
    for l in (1, 2, 3):
        E = _track(obs, plan.phase2[l], "platform")
        lines.append(rotation_axis(E))  # eq. 9 (eq. 4-7 on the platform)
    S = np.empty((3, 3))
    for i in range(3):
        o = [l for l in range(3) if l != i]
        S[i] = closest_point_lines(
            np.array([lines[l][0] for l in o]), np.array([lines[l][1] for l in o])
        )
    out = phase3(s_p, s_r, A, S, A_home)
    out["details"] = {
        "method": "paper",
        "session_lines": [{"point": p.tolist(), "dir": d.tolist()} for p, d in lines],
        "carriage_displacement_ref_to_home": [d.tolist() for d in disp],
        "captures_used": len(plan.phase1) + sum(len(plan.phase2[l]) for l in (1, 2, 3)),
        "general_captures_ignored": len(plan.general),  # the paper's phases use Phase I / II only
    }
    return out
