"""Inverse and forward kinematics of the 3-PRS, valid for any (as-built) geometry.

Each leg imposes two constraints on the spherical joint centre S_i = p + R b_i
(b_i in the platform frame): it lies in the plane through the revolute circle
centre c_i(q_i) normal to the axis s_r,i, and at distance l_i from that centre:

    r_plane,i = (S_i - c_i) . s_r,i = 0
    r_len,i   = |S_i - c_i| - l_i   = 0

Six equations: given q they fix the platform pose (forward kinematics); given
height and tilt they fix q and the parasitic x, y and torsion (inverse
kinematics).  Both are solved by Newton's method with analytic Jacobians, no
symmetry assumption, to ~1e-12 mm.

Orientation for the inverse problem uses tilt-and-torsion angles:
R = Rz(phi) Ry(theta) Rz(-phi) Rz(sigma), theta the tilt, phi its azimuth,
sigma the torsion.  Units: mm, rad.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prs_mocap.common.errors import MocapError
from prs_mocap.common.geometry import rot_y, rot_z, rotation_angle, rotvec_to_matrix, skew

from prs_mocap.rig.geometry import Geometry


# Scaled forward condition number beyond which a pose counts as singular: over
# the ideal workspace the median is ~4 and the 99th percentile ~40, and near
# 100 two assembly modes come within a fraction of a millimetre of each other.
MAX_FORWARD_CONDITION = 50.0
# largest change of a leg elevation or of the platform orientation (rad) in one
# continuation step of forward(); steps are at most 1/4 of the way, and legit
# steps of the workspace change either by a few degrees
MAX_BRANCH_STEP_RAD = np.radians(20.0)


class UnreachablePose(MocapError, ValueError):
    """A pose or actuator vector outside the workspace, or a singular one.

    ``reason`` names the limit that was hit, one of REASONS, so that callers
    can count failures by kind (the message says it in words)."""

    REASONS = ("travel", "tilt", "leg elevation", "inverse singularity",
               "forward singularity", "no convergence")

    def __init__(self, message: str, reason: str = "no convergence"):
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True, eq=False)
class Pose:
    """Platform pose: world point = R @ x_platform + p (mm)."""

    R: np.ndarray
    p: np.ndarray

    def matrix(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R, self.p
        return T

    @property
    def tilt(self) -> float:
        """Angle (rad) between the platform normal and world z."""
        return float(np.arccos(np.clip(self.R[2, 2], -1.0, 1.0)))


def tilt_torsion(theta: float, phi: float, sigma: float) -> np.ndarray:
    """R = Rz(phi) Ry(theta) Rz(-phi) Rz(sigma)."""
    return rot_z(phi) @ rot_y(theta) @ rot_z(sigma - phi)


def joint_centres(geom: Geometry, pose: Pose) -> np.ndarray:
    """(3, 3) spherical joint centres in world, mm."""
    return pose.p + geom.joints_platform @ pose.R.T


def _leg_vectors(geom: Geometry, pose: Pose, q: np.ndarray):
    """Joint centres S (3,3) and circle-centre-to-joint vectors e (3,3), mm."""
    a = geom.arrays
    S = pose.p + a.b @ pose.R.T
    c = a.c0 + (np.asarray(q, dtype=float) + a.off)[:, None] * a.sp
    return S, S - c


def residuals(geom: Geometry, pose: Pose, q: np.ndarray) -> np.ndarray:
    """(6,) constraint residuals (mm): 3 plane then 3 length residuals."""
    _, e = _leg_vectors(geom, pose, q)
    a = geom.arrays
    return np.concatenate([np.einsum("ij,ij->i", e, a.sr), np.linalg.norm(e, axis=1) - a.L])


def _residuals_and_jacobian(
    geom: Geometry, pose: Pose, q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Residuals (6,) and d residuals / d(p, w) with R <- exp(w) R, (6, 6).

    For a row n . S_i: d/dp = n, d/dw = (R b_i) x n.
    """
    S, e = _leg_vectors(geom, pose, q)
    a = geom.arrays
    norm = np.sqrt(np.add.reduce(e * e, axis=1))  # np.linalg.norm(e, axis=1), without its checks
    u = e / norm[:, None]
    lever = S - pose.p
    J = np.empty((6, 6))
    J[:3, :3], J[:3, 3:] = a.sr, _cross_rows(lever, a.sr)
    J[3:, :3], J[3:, 3:] = u, _cross_rows(lever, u)
    r = np.concatenate([np.einsum("ij,ij->i", e, a.sr), norm - a.L])
    return r, J


def _cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products of two (3, 3) arrays: np.cross's operations in its order
    (so bit for bit the same), without its axis handling, which dominated the Newton step."""
    a0, a1, a2 = a.T
    b0, b1, b2 = b.T
    out = np.empty((3, 3))
    out[:, 0], out[:, 1], out[:, 2] = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    return out


def _pose_jacobian(geom: Geometry, pose: Pose, q: np.ndarray) -> np.ndarray:
    return _residuals_and_jacobian(geom, pose, q)[1]


def forward(geom: Geometry, q, initial: Pose | None = None, check: bool = True) -> Pose:
    """Platform pose for commanded actuator displacements q (3,), mm.

    Newton's method on the six constraints from ``initial`` (default: level
    platform at the height the legs allow).  Raises UnreachablePose outside
    the travel, without convergence, or at a (near-)singular configuration.
    """
    q = np.asarray(q, dtype=float)
    if check:
        _check_travel(geom, q)
    if initial is None:
        # homotopy from the level pose of equal displacements (where the level
        # guess is nearly exact) to q, so Newton stays on the assembled branch;
        # a step that fails is halved
        # a step whose solution jumps (to another assembly mode, past the end
        # of the branch) counts as failed too: which mode Newton falls into
        # then depends on rounding, i.e. on the CPU
        qm = np.full(3, q.mean())
        pose = _solve_pose(geom, qm, _level_guess(geom, qm))
        el = leg_elevations(geom, pose, qm)
        s, ds = 0.0, min(1.0, 10.0 / max(np.abs(q - qm).max(), 1e-12))
        while s < 1.0:
            t = min(1.0, s + ds)
            qt = qm + t * (q - qm)
            try:
                nxt = _solve_pose(geom, qt, pose)
                el_nxt = leg_elevations(geom, nxt, qt)
                if (
                    np.abs(el_nxt - el).max() > MAX_BRANCH_STEP_RAD
                    or rotation_angle(nxt.R @ pose.R.T) > MAX_BRANCH_STEP_RAD
                ):
                    raise UnreachablePose("branch jump")
            except UnreachablePose:
                ds /= 2
                if ds < 1e-2:
                    raise UnreachablePose(
                        f"no pose on the assembled branch at q = {np.round(q, 6).tolist()} mm: "
                        f"the branch from the level pose ends at {100 * s:.0f} % of the way, "
                        f"at platform tilt {np.degrees(pose.tilt):.2f} deg "
                        f"(max_tilt_deg {geom.max_tilt_deg:g}), leg elevations "
                        f"{np.round(np.degrees(el), 2).tolist()} deg"
                    ) from None
                continue
            pose, el = nxt, el_nxt
            s, ds = t, min(2 * ds, 0.25)
    else:
        pose = _solve_pose(geom, q, initial)
    if check:
        check_pose(geom, pose, q)
    return pose


def _solve_pose(geom: Geometry, q: np.ndarray, initial: Pose) -> Pose:
    """Newton's method on the six constraints for fixed q, from ``initial``."""
    R, p = initial.R.copy(), initial.p.copy()
    for _ in range(60):
        r, J = _residuals_and_jacobian(geom, Pose(R, p), q)
        try:
            dx = -np.linalg.solve(J, r)
        except np.linalg.LinAlgError:
            raise UnreachablePose(
                f"forward kinematics singular at q = {q.round(6).tolist()} mm",
                "forward singularity",
            ) from None
        p = p + dx[:3]
        R = rotvec_to_matrix(dx[3:]) @ R
        if np.abs(dx).max() < 1e-13 or (np.abs(r).max() < 1e-12 and np.abs(dx).max() < 1e-10):
            break
    pose = Pose(R, p)
    if np.abs(residuals(geom, pose, q)).max() > 1e-9:
        raise UnreachablePose(
            f"forward kinematics did not converge at q = {q.round(6).tolist()} mm"
        )
    return pose


def _level_guess(geom: Geometry, q: np.ndarray) -> Pose:
    """Level platform at the mean height the legs reach (a Newton start)."""
    b = geom.joints_platform
    z = []
    for leg, qi, bi in zip(geom.legs, q, b):
        c = leg.axis_point(qi)
        h = np.hypot(*(bi[:2] - c[:2]))
        z.append(c[2] + np.sqrt(max(leg.leg_length**2 - h**2, 1.0)))
    return Pose(np.eye(3), np.array([0.0, 0.0, float(np.mean(z))]))


def inverse(
    geom: Geometry, z: float, theta: float, phi: float = 0.0, check: bool = True
) -> tuple[np.ndarray, Pose]:
    """Actuator displacements q (3,) and full pose for height z (mm), tilt theta about
    azimuth phi (rad).

    The parasitic x, y and torsion sigma come out of the solution.  Raises
    UnreachablePose if the pose is outside the workspace or singular.
    """
    if check and np.degrees(abs(theta)) > geom.max_tilt_deg + 1e-9:
        raise UnreachablePose(
            f"tilt {np.degrees(theta):.3f} deg exceeds max_tilt_deg {geom.max_tilt_deg:g}", "tilt"
        )
    x = np.zeros(6)  # x, y, sigma, q1, q2, q3
    x[3:] = geom.q_home
    b = geom.joints_platform
    sp = np.array([leg.rail_dir for leg in geom.legs])
    sr = np.array([leg.axis_dir for leg in geom.legs])
    for _ in range(60):
        R = tilt_torsion(theta, phi, x[2])
        pose = Pose(R, np.array([x[0], x[1], z]))
        q = x[3:]
        S, e = _leg_vectors(geom, pose, q)
        r = residuals(geom, pose, q)
        u = e / np.linalg.norm(e, axis=1, keepdims=True)
        J = np.zeros((6, 6))
        dS_dsigma = (R @ skew(np.array([0, 0, 1.0])) @ b.T).T  # (3 legs, 3)
        for i in range(3):
            for row, n in ((i, sr[i]), (3 + i, u[i])):
                J[row, 0], J[row, 1] = n[0], n[1]
                J[row, 2] = n @ dS_dsigma[i]
                J[row, 3 + i] = -n @ sp[i]
        try:
            dx = -np.linalg.solve(J, r)
        except np.linalg.LinAlgError:
            raise UnreachablePose(
                f"inverse kinematics singular at z = {z:g} mm, tilt {np.degrees(theta):g} deg"
            ) from None
        x = x + dx
        if np.abs(dx).max() < 1e-13:
            break
    pose = Pose(tilt_torsion(theta, phi, x[2]), np.array([x[0], x[1], z]))
    q = x[3:].copy()
    if np.abs(residuals(geom, pose, q)).max() > 1e-9:
        raise UnreachablePose(
            f"no inverse kinematics solution at z = {z:g} mm, tilt {np.degrees(theta):g} deg"
        )
    if check:
        _check_travel(geom, q)
        check_pose(geom, pose, q)
    return q, pose


def _check_travel(geom: Geometry, q: np.ndarray) -> None:
    if q.shape != (3,) or not np.all(np.isfinite(q)):
        raise UnreachablePose(f"q must be 3 finite displacements in mm, got {q.tolist()}", "travel")
    bad = (q < geom.q_min - 1e-9) | (q > geom.q_max + 1e-9)
    if bad.any():
        i = int(np.argmax(bad))
        raise UnreachablePose(
            f"actuator {i + 1} at {q[i]:.6g} mm is outside its travel "
            f"[{geom.q_min:g}, {geom.q_max:g}] mm",
            "travel",
        )


def leg_elevations(geom: Geometry, pose: Pose, q: np.ndarray) -> np.ndarray:
    """(3,) angle (rad) of each leg above the plane normal to world z."""
    _, e = _leg_vectors(geom, pose, q)
    return np.arcsin(e[:, 2] / np.linalg.norm(e, axis=1))


def condition_numbers(geom: Geometry, pose: Pose, q: np.ndarray) -> tuple[float, float]:
    """(forward, inverse) singularity indicators.

    forward: condition number of d residuals / d pose with the rotation columns
    scaled by the platform radius (so both are mm); inverse: spread of the
    actuator-to-leg transmission |u_i . s_p,i|.
    """
    Jp = _pose_jacobian(geom, pose, q)
    Jp[:, 3:] /= np.linalg.norm(geom.joints_platform, axis=1).mean()
    _, e = _leg_vectors(geom, pose, q)
    u = e / np.linalg.norm(e, axis=1, keepdims=True)
    dq = np.abs([u[i] @ leg.rail_dir for i, leg in enumerate(geom.legs)])
    return float(np.linalg.cond(Jp)), float(dq.max() / max(dq.min(), 1e-300))


def check_pose(geom: Geometry, pose: Pose, q: np.ndarray) -> None:
    """Raise UnreachablePose if the pose breaks a workspace or singularity limit."""
    if np.degrees(pose.tilt) > geom.max_tilt_deg + 1e-9:
        raise UnreachablePose(
            f"platform tilt {np.degrees(pose.tilt):.3f} deg exceeds "
            f"max_tilt_deg {geom.max_tilt_deg:g} at q = {np.round(q, 6).tolist()} mm",
            "tilt",
        )
    el = np.degrees(leg_elevations(geom, pose, q))
    if el.min() < geom.min_leg_elevation_deg:
        i = int(np.argmin(el))
        raise UnreachablePose(
            f"leg {i + 1} elevation {el[i]:.3f} deg is below min_leg_elevation_deg "
            f"{geom.min_leg_elevation_deg:g} (near singular) at q = {np.round(q, 6).tolist()} mm",
            "leg elevation",
        )
    # the spherical joint must lie inward of its carriage (the assembled branch)
    _, e = _leg_vectors(geom, pose, q)
    for i, leg in enumerate(geom.legs):
        if e[i] @ leg.rail_dir <= 0:
            raise UnreachablePose(
                f"leg {i + 1} is past vertical (inverse singularity) "
                f"at q = {np.round(q, 6).tolist()} mm",
                "inverse singularity",
            )
    cf, _ = condition_numbers(geom, pose, q)
    if cf > MAX_FORWARD_CONDITION:
        raise UnreachablePose(
            f"near a forward singularity (condition {cf:.3g} > {MAX_FORWARD_CONDITION:g}) "
            f"at q = {np.round(q, 6).tolist()} mm",
            "forward singularity",
        )
