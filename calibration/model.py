"""The as-built kinematic + marker model identified by the ML fit.

Parameters (full vector theta; mm, rad), per leg i = 1..3, 12 values:

    rail origin   3  coefficients on the basis (design s_p, e1, e2) added to a base point
    s_p           2  tangent coordinates: s_p = unit(s_p0 + a t1 + b t2)
    s_r           2  tangent coordinates, likewise
    leg length    1
    q offset      1  true displacement = commanded q + offset
    joint b_i     3  spherical joint centre in the platform frame

then 3 local coordinates (body frame of prs_mocap.rig.bodies) per model marker
(platform, leg<i>, carriage<i>; rail markers carry no kinematic information
and are not modelled).

Gauge freedoms (exact redundancies; held at their start values by the fit's choice):

- rail origin along s_p vs actuator offset (c = o + (q + offset) s_p): the
  origin's coefficient on the design s_p is fixed, so the reported q_offset
  is relative to the design rail origin;
- the platform frame (6 rigid dofs of b_i together with the platform
  markers): b_1 (x, y, z), b_2 (y, z) and b_3 (z) are fixed (a 3-2-1 frame).

Any further rank deficiency of a particular plan is found by QR with column
pivoting of the Jacobian (ml.py).  Predictions are vectorised over captures;
the platform pose of each capture comes from prs_mocap.rig.kinematics.forward.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from prs_mocap.common.geometry import rotvec_to_matrix
from prs_mocap.rig.geometry import Geometry, LegGeometry

UP = np.array([0.0, 0.0, 1.0])
KIN_PER_LEG = 12
N_KIN = 3 * KIN_PER_LEG
# offsets inside a leg block
O_, SP_, SR_, L_, D_, B_ = 0, 3, 5, 7, 8, 9


def tangent_basis(v: np.ndarray) -> np.ndarray:
    """(2, 3) orthonormal vectors perpendicular to unit v."""
    a = np.eye(3)[int(np.argmin(np.abs(v)))]
    t1 = np.cross(v, a)
    t1 /= np.linalg.norm(t1)
    return np.array([t1, np.cross(v, t1)])


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (faster than np.cross for small arrays)."""
    a, b = np.broadcast_arrays(a, b)
    return np.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@dataclass
class MarkerLayout:
    """Model markers grouped by body. labels[k] on bodies[k]."""

    labels: list[str]
    bodies: list[str]

    def index(self, body: str) -> np.ndarray:
        return np.array([k for k, b in enumerate(self.bodies) if b == body], dtype=int)


@dataclass
class Model:
    """Base values + parameter vector decoding, and the vectorised marker prediction."""

    o_base: np.ndarray  # (3, 3) rail origin base points (world, mm)
    o_basis: np.ndarray  # (3, 3, 3) per leg rows: design s_p, e1, e2
    sp_base: np.ndarray  # (3, 3)
    sp_tan: np.ndarray  # (3, 2, 3)
    sr_base: np.ndarray
    sr_tan: np.ndarray
    layout: MarkerLayout
    design: Geometry  # limits (q_min, q_max, q_home, ...) only

    def __post_init__(self):
        self.idx = {b: self.layout.index(b) for b in set(self.layout.bodies)}
        self.n_markers = len(self.layout.labels)
        self.n_params = N_KIN + 3 * self.n_markers

    # ------------------------------------------------------------ names and gauge
    def names(self) -> list[str]:
        out = []
        for i in range(1, 4):
            out += [f"leg{i}.rail_origin.{c}" for c in ("along_s_p", "e1", "e2")]
            out += [
                f"leg{i}.s_p.t1",
                f"leg{i}.s_p.t2",
                f"leg{i}.s_r.t1",
                f"leg{i}.s_r.t2",
                f"leg{i}.leg_length",
                f"leg{i}.q_offset",
            ]
            out += [f"leg{i}.joint_platform.{c}" for c in "xyz"]
        for lab in self.layout.labels:
            out += [f"marker.{lab}.{c}" for c in "xyz"]
        return out

    def gauge_fixed(self) -> list[int]:
        """Indices held fixed for the exact gauge freedoms (see module docstring)."""
        fixed = [i * KIN_PER_LEG + O_ for i in range(3)]
        held = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))  # (leg, xyz) of joint_platform
        fixed += [i * KIN_PER_LEG + B_ + c for i, c in held]
        return sorted(fixed)

    # ------------------------------------------------------------ decoding
    def decode(self, th: np.ndarray):
        k = th[:N_KIN].reshape(3, KIN_PER_LEG)
        O = self.o_base + np.einsum("ic,ica->ia", k[:, O_ : O_ + 3], self.o_basis)
        SP = _unit(self.sp_base + np.einsum("ic,ica->ia", k[:, SP_ : SP_ + 2], self.sp_tan))
        SR = _unit(self.sr_base + np.einsum("ic,ica->ia", k[:, SR_ : SR_ + 2], self.sr_tan))
        return (
            O,
            SP,
            SR,
            k[:, L_].copy(),
            k[:, D_].copy(),
            k[:, B_ : B_ + 3].copy(),
            th[N_KIN:].reshape(-1, 3),
        )

    def geometry(self, th: np.ndarray) -> Geometry:
        O, SP, SR, L, D, B, _ = self.decode(th)
        legs = tuple(
            LegGeometry(
                rail_origin=O[i].copy(),
                rail_dir=SP[i].copy(),
                axis_dir=SR[i].copy(),
                leg_length=float(L[i]),
                joint_platform=B[i].copy(),
                q_offset=float(D[i]),
            )
            for i in range(3)
        )
        return replace(self.design, legs=legs)

    def encode_kinematics(self, geom: Geometry) -> np.ndarray:
        """Kinematic block (36,) of a geometry, relative to this model's bases (directions by
        tangent projection)."""
        out = np.zeros(N_KIN)
        for i, leg in enumerate(geom.legs):
            s = i * KIN_PER_LEG
            d = np.asarray(leg.rail_dir) / np.linalg.norm(leg.rail_dir)
            out[s + SP_ : s + SP_ + 2] = self.sp_tan[i] @ d / (self.sp_base[i] @ d)
            r = np.asarray(leg.axis_dir) / np.linalg.norm(leg.axis_dir)
            r = r if r @ self.sr_base[i] > 0 else -r
            out[s + SR_ : s + SR_ + 2] = self.sr_tan[i] @ r / (self.sr_base[i] @ r)
            out[s + O_ : s + O_ + 3] = np.linalg.solve(
                self.o_basis[i].T, np.asarray(leg.rail_origin) - self.o_base[i]
            )
            out[s + L_] = leg.leg_length
            out[s + D_] = leg.q_offset
            out[s + B_ : s + B_ + 3] = leg.joint_platform
        return out

    # ------------------------------------------------------------ prediction
    def frames(self, th: np.ndarray, R: np.ndarray, p: np.ndarray, q: np.ndarray):
        """Body frames per capture and the constraint residuals.

        R (C,3,3), p (C,3): platform poses; q (C,3) commanded mm.
        Returns dict body -> (rot (C,3,3), origin (C,3)), and g (C,6).
        """
        O, SP, SR, L, D, B, _ = self.decode(th)
        c = O[None] + (q + D[None])[:, :, None] * SP[None]  # (C,3,3) circle centres
        S = p[:, None, :] + np.einsum("cab,ib->cia", R, B)  # (C,3,3)
        e = S - c
        ne = np.linalg.norm(e, axis=2)
        g = np.concatenate([np.einsum("cia,ia->ci", e, SR), ne - L[None]], axis=1)
        fr = {"platform": (R, p)}
        C = len(q)
        for i in range(3):
            x = SP[i]
            z = UP - (UP @ x) * x
            z /= np.linalg.norm(z)
            Rr = np.stack([x, cross(z, x), z], axis=1)
            fr[f"carriage{i + 1}"] = (np.broadcast_to(Rr, (C, 3, 3)), c[:, i])
            xl = e[:, i] / ne[:, i, None]
            yl = SR[i][None] - (xl @ SR[i])[:, None] * xl
            yl /= np.linalg.norm(yl, axis=1, keepdims=True)
            fr[f"leg{i + 1}"] = (np.stack([xl, yl, cross(xl, yl)], axis=2), c[:, i])
        return fr, g

    def predict(self, th: np.ndarray, R: np.ndarray, p: np.ndarray, q: np.ndarray):
        """(X (C, M, 3) world marker centres mm, g (C, 6), frames)."""
        fr, g = self.frames(th, R, p, q)
        M = th[N_KIN:].reshape(-1, 3)
        X = np.empty((len(q), self.n_markers, 3))
        for body, ix in self.idx.items():
            Rb, ob = fr[body]
            X[:, ix] = np.einsum("cab,mb->cma", Rb, M[ix]) + ob[:, None, :]
        return X, g, fr

    def perturb_pose(self, R, p, xi):
        """Pose (exp(w) R, p + dp) for xi (C, 6) or (6,) = (dp, w)."""
        xi = np.broadcast_to(xi, (len(p), 6))
        Rn = np.array([rotvec_to_matrix(w) for w in xi[:, 3:]]) @ R
        return Rn, p + xi[:, :3]


def build_model(
    design: Geometry, layout: MarkerLayout, start: Geometry
) -> tuple[Model, np.ndarray]:
    """Model with bases at the start geometry, and its kinematic start vector (markers zero)."""
    o_basis = np.empty((3, 3, 3))
    for i, leg in enumerate(design.legs):
        sp = leg.rail_dir / np.linalg.norm(leg.rail_dir)
        o_basis[i] = np.vstack([sp, tangent_basis(sp)])
    sp = np.array([l.rail_dir / np.linalg.norm(l.rail_dir) for l in start.legs])
    sr = np.array([l.axis_dir / np.linalg.norm(l.axis_dir) for l in start.legs])
    m = Model(
        o_base=np.array([l.rail_origin for l in start.legs], dtype=float),
        o_basis=o_basis,
        sp_base=sp,
        sp_tan=np.array([tangent_basis(v) for v in sp]),
        sr_base=sr,
        sr_tan=np.array([tangent_basis(v) for v in sr]),
        layout=layout,
        design=design,
    )
    th = np.zeros(m.n_params)
    th[:N_KIN] = m.encode_kinematics(start)
    return m, th
