"""Views a known solid partly hides: the line of sight to a marker sphere grazes a body.

A marker's image is the silhouette of a sphere; a solid between the camera and
the sphere that comes within the silhouette's cone cuts part of the disc away,
and the centroid moves towards the uncut side.  A cut of under 1.5 % of the
disc's light passes the photometric test (reconstruction/flux.py) yet moves the
centroid by several hundredths of a pixel, the same way in every capture of a
marker that rides on the body that hides it (a leg marker seen past its own
leg).  With the solids where the user's drawing and commanded pose put them,
such views can be named before they bias a point.

Solids are boxes and finite cylinders, world frame, mm (``Solid``).  Numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "Solid",
    "body_solids",
    "clearance_mm",
    "glint_clearance_mm",
    "view_clearance_mm",
    "keep_two_views",
]


@dataclass(frozen=True, eq=False)
class Solid:
    """A box (half extents along local x, y, z) or a cylinder (radius, half length along
    local z); ``matrix`` (4x4, mm) maps local to world."""

    kind: str
    matrix: np.ndarray
    half: np.ndarray  # box: (3,) half edges; cylinder: (radius, half length)

    def distance(self, P: np.ndarray) -> np.ndarray:
        """Distance (mm) of world points P (..., 3) to the solid (0 inside)."""
        R, t = self.matrix[:3, :3], self.matrix[:3, 3]
        L = (P - t) @ R  # world -> local
        if self.kind == "box":
            q = np.maximum(np.abs(L) - self.half, 0.0)
            return np.linalg.norm(q, axis=-1)
        radial = np.maximum(np.hypot(L[..., 0], L[..., 1]) - self.half[0], 0.0)
        axial = np.maximum(np.abs(L[..., 2]) - self.half[1], 0.0)
        return np.hypot(radial, axial)


def body_solids(body_shapes: dict, T: dict[str, np.ndarray]) -> list[Solid]:
    """Solids of bodies' shapes ({body: [prs_mocap.rig.bodies.Shape]}, body frame) at body
    transforms T ({body: 4x4 world from body}, mm): what the design draws where the
    commanded pose puts it."""
    out = []
    for body, lst in body_shapes.items():
        for sh in lst:
            half = (
                np.array(sh.size_mm) / 2
                if sh.kind == "box"
                else np.array([sh.radius_mm, sh.length_mm / 2])
            )
            out.append(Solid(sh.kind, T[body] @ sh.matrix, half))
    return out


def clearance_mm(
    centres: np.ndarray,
    X: np.ndarray,
    radius_mm: float,
    solids: list[Solid],
    reach_mm: float = 600.0,
    step_mm: float = 2.0,
) -> np.ndarray:
    """(C, P) clearance (mm) between each line of sight and the solids: the least
    distance of any solid to the sight line from camera centre c to point X, over the
    stretch in front of the sphere (from radius_mm to reach_mm towards the camera),
    less the silhouette cone's radius there.  Negative: the solid cuts into the disc.

    centres: (C, 3) camera centres; X: (P, 3) marker centres (mm, world)."""
    C, P = len(centres), len(X)
    out = np.full((C, P), np.inf)
    if not solids or C == 0 or P == 0:
        return out
    s = np.arange(radius_mm, reach_mm + step_mm, step_mm)  # (S,) mm in front of the centre
    d = centres[:, None, :] - X[None, :, :]  # (C, P, 3)
    D = np.linalg.norm(d, axis=-1)
    u = d / D[..., None]
    pts = X[None, :, None, :] + u[:, :, None, :] * s[None, None, :, None]  # (C, P, S, 3)
    # the silhouette cone narrows towards the camera: radius r (D - s) / sqrt(D^2 - r^2)
    cone = (
        radius_mm * (D[..., None] - s) / np.sqrt(np.maximum(D**2 - radius_mm**2, 1e-9))[..., None]
    )
    for solid in solids:
        gap = solid.distance(pts) - cone
        out = np.minimum(out, gap.min(axis=-1))
    return out


def glint_clearance_mm(
    centres: np.ndarray, X: np.ndarray, radius_mm: float, solids: list[Solid], step_mm: float = 2.0
) -> np.ndarray:
    """(C, P) distance (mm, at the marker's depth) from each marker's silhouette to the
    strobe glint of the nearest cylinder (the strobe rings the lens, so a cylinder
    glints along the line where its surface faces the camera); negative: the glint
    lies on the disc.  A glint near the disc adds its light to the blob's rim."""
    C, P = len(centres), len(X)
    out = np.full((C, P), np.inf)
    d = X[None, :, :] - centres[:, None, :]  # (C, P, 3) camera -> marker
    D = np.linalg.norm(d, axis=-1)
    u = d / D[..., None]
    for solid in solids:
        if solid.kind != "cylinder":
            continue
        R, t = solid.matrix[:3, :3], solid.matrix[:3, 3]
        a = R[:, 2]
        ts = np.arange(-solid.half[1], solid.half[1] + step_mm, step_mm)
        axis_pts = t + ts[:, None] * a  # (T, 3)
        w = centres[:, None, :] - axis_pts[None]  # (C, T, 3) towards the camera
        w -= (w @ a)[..., None] * a
        n = w / np.maximum(np.linalg.norm(w, axis=-1, keepdims=True), 1e-9)
        G = axis_pts[None] + solid.half[0] * n  # (C, T, 3) glint line
        g = G - centres[:, None, :]
        g /= np.linalg.norm(g, axis=-1, keepdims=True)
        # angle between the sight lines to the marker and to each glint point, as mm at the marker
        cosang = np.clip(np.einsum("cpk,ctk->cpt", u, g), -1.0, 1.0)
        lateral = D[..., None] * np.sqrt(1.0 - cosang**2)
        out = np.minimum(out, lateral.min(axis=-1) - radius_mm)
    return out


def view_clearance_mm(
    centres: np.ndarray,
    X: np.ndarray,
    radius_mm: float,
    solids: list[Solid],
    margin_mm: float,
    glint_margin_mm: float,
) -> np.ndarray:
    """(C, P) the smaller of the sight line's clearance less ``margin_mm`` and the glint's
    less ``glint_margin_mm`` (mm): negative where a view is at risk (inf for a non-finite X)."""
    ok = np.isfinite(X).all(axis=1)
    out = np.full((len(centres), len(X)), np.inf)
    if ok.any():
        out[:, ok] = np.minimum(
            clearance_mm(centres, X[ok], radius_mm, solids) - margin_mm,
            glint_clearance_mm(centres, X[ok], radius_mm, solids) - glint_margin_mm,
        )
    return out


def keep_two_views(seen: np.ndarray, clear: np.ndarray) -> np.ndarray:
    """(..., C) the views of ``seen`` (..., C) kept when the views at risk (clear < 0) are
    dropped riskiest first while a point keeps two views (the reconstruction's rule)."""
    risky = seen & (clear < 0)
    order = np.argsort(np.where(risky, clear, np.inf), axis=-1, kind="stable")
    rank = np.empty_like(order)
    np.put_along_axis(rank, order, np.arange(seen.shape[-1]), axis=-1)
    allowed = np.maximum(seen.sum(-1, keepdims=True) - 2, 0)
    return seen & ~(risky & (rank < allowed))
