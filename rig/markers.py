"""Marker sets: retroreflective marker centres glued on each rigid body.

Markers sit on the body's surface on a short stem; a marker centre is
``surface point + (stem + radius) * normal``.  The layout is seeded and
arbitrary (as the paper allows) but well conditioned: markers on one body are
at least three diameters apart and, on bodies with three or more markers, all
pairwise distances differ by at least 5 mm so that labelling by distances is
unambiguous.  Counts per body come from the scene (paper's Figure 4 by default).

Labels: ``platform.<j>``, ``leg<i>.<j>``, ``carriage<i>.<j>``, ``rail<i>.<j>``.
Positions are mm in the body frames of :mod:`prs_mocap.rig.bodies`.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from typing import Callable

import numpy as np

from prs_mocap.common.rng import stable_rng
from prs_mocap.rig.geometry import Geometry
from prs_mocap.rig.scene import Scene, SceneError


@dataclass(frozen=True, eq=False)
class MarkerSet:
    """labels[k] is glued on body bodies[k] at local[k] (mm), stem along normals[k]."""

    labels: tuple[str, ...]
    bodies: tuple[str, ...]
    local: np.ndarray
    normals: np.ndarray

    def world(self, transforms: dict[str, np.ndarray]) -> np.ndarray:
        """(N, 3) world marker centres (mm) for body transforms (4x4, mm)."""
        out = np.empty_like(self.local)
        for body in set(self.bodies):
            idx = [k for k, b in enumerate(self.bodies) if b == body]
            T = transforms[body]
            out[idx] = self.local[idx] @ T[:3, :3].T + T[:3, 3]
        return out

    def world_dict(self, transforms: dict[str, np.ndarray]) -> dict[str, list[float]]:
        return {lab: xyz.tolist() for lab, xyz in zip(self.labels, self.world(transforms))}

    def templates(self) -> dict[str, dict[str, list[float]]]:
        """{body: {label: xyz in body frame}}: the rigid-body templates for labelling."""
        out: dict[str, dict[str, list[float]]] = {}
        for lab, body, xyz in zip(self.labels, self.bodies, self.local):
            out.setdefault(body, {})[lab] = xyz.tolist()
        return out

    def of_body(self, body: str) -> list[int]:
        return [k for k, b in enumerate(self.bodies) if b == body]


Sampler = Callable[[np.random.Generator, int], tuple[np.ndarray, np.ndarray]]


def _greedy(
    rng: np.random.Generator,
    n: int,
    sample: Sampler,
    min_sep: float,
    tries: int,
    stall: int | None = None,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """One greedy rejection-sampling pass: up to n (centre, normal) pairs meeting the
    separation rules, within ``tries`` samples (and ``stall`` samples without a new one)."""
    pts: list[np.ndarray] = []
    nrm: list[np.ndarray] = []
    since = 0
    for _ in range(tries):
        if len(pts) == n or (stall is not None and since >= stall):
            break
        since += 1
        p, nv = sample(rng, len(pts))
        if any(np.linalg.norm(p - o) < min_sep for o in pts):
            continue
        cand = pts + [p]
        if len(cand) >= 3:
            d = sorted(np.linalg.norm(a - b) for a, b in combinations(cand, 2))
            if min(np.diff(d)) < 5.0:
                continue
        pts.append(p)
        nrm.append(nv)
        since = 0
    return pts, nrm


def _place(
    rng: np.random.Generator,
    n: int,
    sample: Sampler,
    min_sep: float,
    body: str,
    tries: int = 20000,
    restarts: int = 200,
    stall: int = 2000,
) -> tuple[np.ndarray, np.ndarray]:
    """Rejection-sample n (centre, normal) pairs meeting the separation rules.

    The greedy pass can paint itself into a corner (the first carriage marker near
    the middle leaves no room for the second one three diameters away), so a failed
    pass restarts from scratch, drawing on from the same generator (deterministic),
    up to ``restarts`` times; a restart gives up after ``stall`` samples without a new
    marker.  The first pass is the original one (``tries`` samples), so a layout that
    placed at the first pass is unchanged."""
    pts, nrm = _greedy(rng, n, sample, min_sep, tries)
    for _ in range(restarts):
        if len(pts) == n:
            break
        pts, nrm = _greedy(rng, n, sample, min_sep, tries, stall)
    if len(pts) < n:
        raise SceneError(
            f"cannot place {n} markers on body '{body}' three diameters apart: "
            f"lower the marker count or the diameter in [markers]"
        )
    return np.array(pts).reshape(n, 3), np.array(nrm).reshape(n, 3)


def marker_set(scene: Scene, geom: Geometry) -> MarkerSet:
    """The scene's seeded marker layout on the bodies of ``geom`` (design or as-built),
    drawn from [markers] layout_base_seed (default: the scene seed) and layout_seed."""
    mk, b = scene.markers, scene.bodies
    rad = mk.diameter_mm / 2
    off = mk.stem_length_mm + rad  # surface to marker centre
    along, across, height = b.carriage_size_mm
    rail_w, _ = b.rail_size_mm
    min_sep = 3 * mk.diameter_mm
    up = np.array([0.0, 0.0, 1.0])
    labels: list[str] = []
    bodies: list[str] = []
    local: list[np.ndarray] = []
    normals: list[np.ndarray] = []

    def add(body: str, n: int, sample: Sampler, prefix: str) -> None:
        if n == 0:
            return
        base = scene.seed if mk.layout_base_seed is None else mk.layout_base_seed
        rng = stable_rng(base, mk.layout_seed, "markers", body)
        p, nv = _place(rng, n, sample, min_sep, body)
        for j in range(n):
            labels.append(f"{prefix}.{j + 1}")
            bodies.append(body)
        local.append(p)
        normals.append(nv)

    rp = float(np.linalg.norm(geom.joints_platform[:, :2], axis=1).max())
    r_disc = rp + b.platform_margin_mm

    def platform(rng, _k):
        r = r_disc * np.sqrt(rng.uniform(0.12, 0.8))
        a = rng.uniform(0, 2 * np.pi)
        return np.array([r * np.cos(a), r * np.sin(a), b.platform_thickness_mm + off]), up

    add("platform", mk.platform, platform, "platform")
    for i, leg in enumerate(geom.legs, start=1):
        L = leg.leg_length

        def leg_s(rng, _k, L=L):
            x = rng.uniform(0.15, 0.75) * L
            psi = np.radians(rng.uniform(35, 145))
            n = np.array([0.0, np.cos(psi), -np.sin(psi)])  # faces the -z (upper) side
            return np.array([x, 0.0, 0.0]) + (b.leg_radius_mm + off) * n, n

        def carriage_s(rng, _k):
            x = rng.uniform(-0.45, -0.2) * along
            y = rng.uniform(-0.42, 0.42) * across
            return np.array([x, y, off]), up

        x0 = geom.q_min - along / 2 - b.rail_margin_mm
        x1 = geom.q_max + along / 2 + b.rail_margin_mm

        def rail_s(rng, k, x0=x0, x1=x1):
            lo, hi = (
                (x0 + 10, x0 + b.rail_margin_mm - 10)
                if k % 2 == 0
                else (x1 - b.rail_margin_mm + 10, x1 - 10)
            )
            x = rng.uniform(lo, hi)
            y = rng.uniform(-0.3, 0.3) * rail_w
            return np.array([x, y, -height + off]), up

        add(f"leg{i}", mk.leg, leg_s, f"leg{i}")
        add(f"carriage{i}", mk.carriage, carriage_s, f"carriage{i}")
        add(f"rail{i}", mk.rail, rail_s, f"rail{i}")
    if not labels:
        return MarkerSet((), (), np.zeros((0, 3)), np.zeros((0, 3)))
    return MarkerSet(tuple(labels), tuple(bodies), np.vstack(local), np.vstack(normals))
