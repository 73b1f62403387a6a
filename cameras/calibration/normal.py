"""The bundle adjustment's normal equations, assembled straight from its
per-observation derivative blocks (no sparse Jacobian, no sparse products).

Every observation (two residual rows, u and v) depends on its camera's columns
(intrinsics and extrinsics, 12; the fixed camera's extrinsics are none) and on one
object's: its wand frame's pose (5 columns, a k x k block of lm.py's ``blocks``)
or the static object's pose (6, with the cameras among the dense columns).  The
reweighted Gauss-Newton system J^T W J dx = -J^T g of cameras/calibration/lm.py is
then, per camera, one small dense product of its observations' camera derivatives
(a BLAS call), per object the sum of its observations' products, and the
camera-frame coupling scattered by np.bincount into the dense (non-frame x frame)
part.  Where everything goes is fixed by the observations: worked out once
(:meth:`NormalPlan.build`), each iteration is a few batched products.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ObservationBlock", "NormalPlan"]

N_CAM_COLS = 12


@dataclass
class ObservationBlock:
    """One kind of observation: per observation its camera (n,) and object (n,);
    the (reduced) columns of every camera (C, 12) and object (n_obj, m) (-1: not a
    parameter).  Its derivatives (n, 2, 12 + m): by the camera's columns, then the
    object's."""

    cam: np.ndarray
    cam_cols: np.ndarray
    obj: np.ndarray
    obj_cols: np.ndarray


@dataclass
class _Plan:
    """An observation block's scatter plan: its rows, each camera's observations and
    dense positions, its objects' positions (frame or dense) and the camera-frame
    coupling's flat targets in H_df."""

    rows: tuple[int, int]
    cam_sel: list[np.ndarray]
    cam_pos: list[tuple[np.ndarray, np.ndarray]]  # (which of the 12, dense index)
    obj: np.ndarray
    m: int
    n_obj: int
    frames: bool  # the objects are frames (their columns a..b-1) or dense
    obj_pos: np.ndarray  # (n_obj, m): frame-relative column or dense index
    df_sel: np.ndarray
    df_tgt: np.ndarray


@dataclass
class NormalPlan:
    """The scatter plan of a bundle's normal equations over n reduced columns, the
    columns a..b-1 being per-frame k x k blocks (lm.py's ``blocks``)."""

    n: int
    blocks: tuple[int, int, int]
    di: np.ndarray  # the non-frame (dense) columns, in order
    plans: list[_Plan]

    @classmethod
    def build(cls, obs: list[ObservationBlock], n: int, blocks) -> "NormalPlan":
        """obs: the observation blocks, their residual rows following each other (two
        per observation)."""
        a, b, k = blocks
        di = np.concatenate([np.arange(a), np.arange(b, n)])
        pos_d = -np.ones(n + 1, int)  # index n: "not a parameter" (-1) maps to -1
        pos_d[di] = np.arange(di.size)
        plans, r0 = [], 0
        for ob in obs:
            cam_sel = [np.flatnonzero(ob.cam == c) for c in range(len(ob.cam_cols))]
            cam_pos = []
            for cc in ob.cam_cols:
                j = np.flatnonzero(cc >= 0)
                cam_pos.append((j, pos_d[cc[j]]))
            oc = ob.obj_cols
            frames = bool(np.all((oc >= a) & (oc < b)))
            obj_pos = oc - a if frames else pos_d[np.where(oc >= 0, oc, n)]
            df_sel = df_tgt = np.zeros(0, int)
            if frames:
                ccol = pos_d[np.where(ob.cam_cols >= 0, ob.cam_cols, n)][ob.cam]  # (n_o, 12)
                t = ccol[:, :, None] * (b - a) + obj_pos[ob.obj][:, None, :]
                ok = np.broadcast_to(ccol[:, :, None] >= 0, t.shape)
                df_sel = np.flatnonzero(ok.ravel())
                df_tgt = t.ravel()[df_sel]
            nr = 2 * len(ob.cam)
            plans.append(
                _Plan(
                    (r0, r0 + nr),
                    cam_sel,
                    cam_pos,
                    ob.obj,
                    oc.shape[1],
                    len(oc),
                    frames,
                    obj_pos,
                    df_sel,
                    df_tgt,
                )
            )
            r0 += nr
        return cls(n, blocks, di, plans)

    def __call__(self, parts: list[np.ndarray], w: np.ndarray, gw: np.ndarray):
        """parts[k] (n_k, 2, 12 + m_k) derivatives of each observation block's u and v
        rows; w, gw (rows,) the rows' Hessian weights and weighted residuals
        (lm._loss).  Returns ((H_dd, H_df, H_ff, di), g): lm.py's Schur parts of
        J^T W J and J^T gw."""
        a, b, k = self.blocks
        nd, nf = self.di.size, b - a
        S = _Sums(
            np.zeros(self.n),
            np.zeros(nd),
            np.zeros((nd, nd)),
            np.zeros(nd * nf),
            np.zeros((nf // k, k, k)),
        )
        for P, pl in zip(parts, self.plans):
            r0, r1 = pl.rows
            Pw = P * w[r0:r1].reshape(-1, 2)[:, :, None]
            go = (P * gw[r0:r1].reshape(-1, 2)[:, :, None]).sum(1)  # (n, 12 + m)
            _camera_terms(S, pl, P, Pw, go)
            _object_terms(S, pl, P, Pw, go, a, k)
        S.g[self.di] += S.gd
        return (S.Hdd, S.Hdf.reshape(nd, nf), S.Hff, self.di), S.g


@dataclass
class _Sums:
    """The normal equations being summed: gradient (all columns), its dense part,
    H_dd, H_df (flat), H_ff."""

    g: np.ndarray
    gd: np.ndarray
    Hdd: np.ndarray
    Hdf: np.ndarray
    Hff: np.ndarray


def _camera_terms(S: _Sums, pl: _Plan, P, Pw, go) -> None:
    """Per camera: its columns' block of H_dd and gradient (one product of all its
    observations' derivatives) and, for a dense object, the camera x object block."""
    Pc, Pwc, Po = P[..., :N_CAM_COLS], Pw[..., :N_CAM_COLS], P[..., N_CAM_COLS:]
    for sel, (j, pos) in zip(pl.cam_sel, pl.cam_pos):
        if not sel.size or not j.size:
            continue
        A = Pc[sel][:, :, j].reshape(-1, j.size)
        Aw = Pwc[sel][:, :, j].reshape(-1, j.size)
        S.Hdd[np.ix_(pos, pos)] += Aw.T @ A
        S.gd[pos] += go[sel][:, j].sum(0)
        if not pl.frames:  # camera x the static object's pose, both dense
            po = pl.obj_pos[pl.obj[sel]][0]
            ok = po >= 0
            C = Aw.T @ Po[sel][:, :, ok].reshape(-1, int(ok.sum()))
            S.Hdd[np.ix_(pos, po[ok])] += C
            S.Hdd[np.ix_(po[ok], pos)] += C.T


def _object_terms(S: _Sums, pl: _Plan, P, Pw, go, a: int, k: int) -> None:
    """Per object (frame or static pose): the sum of its observations' products and
    gradients; for frames also the camera x frame coupling (H_df)."""
    Po, Pwo = P[..., N_CAM_COLS:], Pw[..., N_CAM_COLS:]
    m, n_obj = pl.m, pl.n_obj
    Hoo = np.swapaxes(Pwo, 1, 2) @ Po  # (n, m, m) per observation
    Hoo = np.stack(
        [np.bincount(pl.obj, Hoo[:, i, j], minlength=n_obj) for i in range(m) for j in range(m)],
        axis=1,
    ).reshape(n_obj, m, m)
    gob = np.stack(
        [np.bincount(pl.obj, go[:, N_CAM_COLS + i], minlength=n_obj) for i in range(m)], axis=1
    )
    if pl.frames:
        S.Hff[pl.obj_pos[:, 0] // k] += Hoo
        S.g[a + pl.obj_pos] += gob
        Hco = (np.swapaxes(Pw[..., :N_CAM_COLS], 1, 2) @ Po).ravel()
        S.Hdf += np.bincount(pl.df_tgt, Hco[pl.df_sel], minlength=S.Hdf.size)
        return
    for o in range(n_obj):
        ok = pl.obj_pos[o] >= 0
        po = pl.obj_pos[o][ok]
        S.Hdd[np.ix_(po, po)] += Hoo[o][np.ix_(ok, ok)]
        S.gd[po] += gob[o][ok]
