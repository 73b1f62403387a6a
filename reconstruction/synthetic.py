"""Synthetic test data: camera rings, marker clouds and anti-aliased blob images.

Used by tests and benchmarks (real images come from Blender). Markers are
spheres (radius in mm) drawn as supersampled discs centred on the projection of
the sphere centre, with a soft radial profile; radiance peak ~ `peak`.
"""

from __future__ import annotations

import numpy as np

from prs_mocap.cameras.model import Camera

__all__ = [
    "camera_ring",
    "render_markers",
    "random_markers",
    "moving_bodies",
    "LFRAME5_MM",
    "lframe_among_strays",
]

# a five-marker L-frame (mm; x arm 0, 160, 400; y arm 110, 260; all 26 mm up): with two
# markers on the y arm, the harder case for identifying it among strays
LFRAME5_MM = np.array([[0, 0, 26], [160, 0, 26], [400, 0, 26], [0, 110, 26], [0, 260, 26.0]])


def camera_ring(
    n: int = 8,
    radius_mm: float = 2000.0,
    heights_mm=(1200.0, 1800.0),
    target=(0.0, 0.0, 150.0),
    lens_mm: float = 12.0,
    sensor_mm: float = 6.524,
    width: int = 659,
    height: int = 493,
    dist=None,
    phase: float = 0.0,
) -> list[Camera]:
    """n cameras on a ring, heights alternating between heights_mm, aimed at target."""
    fx = lens_mm * width / sensor_mm
    cams = []
    for i in range(n):
        a = phase + 2 * np.pi * i / n
        h = heights_mm[i % len(heights_mm)]
        C = (radius_mm * np.cos(a), radius_mm * np.sin(a), h)
        cams.append(Camera.look_at(f"cam{i + 1}", C, target, fx, width, height, dist=dist))
    return cams


def random_markers(
    rng: np.random.Generator,
    n: int,
    half_extent=(300.0, 300.0, 150.0),
    center=(0, 0, 150.0),
    min_sep_mm: float = 40.0,
) -> np.ndarray:
    """n points (mm) uniformly in a box with a minimum separation."""
    pts: list[np.ndarray] = []
    he = np.asarray(half_extent)
    while len(pts) < n:
        p = np.asarray(center) + rng.uniform(-1, 1, 3) * he
        if all(np.linalg.norm(p - q) >= min_sep_mm for q in pts):
            pts.append(p)
    return np.array(pts)


def lframe_among_strays(
    rng: np.random.Generator,
    n_strays: int,
    noise_mm: float = 0.1,
    scale: float = 1.0,
    near: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """LFRAME5_MM times ``scale`` (a wrong wand length) plus N(0, noise_mm) noise, among
    n_strays stray points: uniform in a 1 m box around the L-frame (x -300..700,
    y -400..500, z 0..400 mm) or, ``near``, within ~15 mm of its markers (near-misses of
    its distance pattern); shuffled.  Returns (points (P, 3) mm, indices of the L-frame's
    markers among them)."""
    pts = LFRAME5_MM * scale + rng.normal(0, noise_mm, LFRAME5_MM.shape)
    if near:
        idx = rng.integers(0, len(LFRAME5_MM), n_strays)
        strays = LFRAME5_MM[idx] * scale + rng.normal(0, 15, (n_strays, 3))
    else:
        strays = rng.uniform([-300, -400, 0], [700, 500, 400], (n_strays, 3))
    allp = np.concatenate([pts, strays])
    order = rng.permutation(len(allp))
    inv = np.argsort(order)
    return allp[order], inv[: len(LFRAME5_MM)]


def moving_bodies(
    rng: np.random.Generator,
    X: np.ndarray,
    bodies: list[np.ndarray],
    n_frames: int,
    rate_hz: float = 200.0,
    amplitude_mm: float = 50.0,
    angle_deg: float = 20.0,
    freq_hz: float = 1.0,
) -> np.ndarray:
    """Marker positions (n_frames, N, 3) mm of rigid bodies swaying about their
    rest pose X (N,3): each body (indices into X) translates by amplitude_mm
    along a random direction and turns by angle_deg about a random axis through
    its centroid, both sinusoidally at freq_hz with random phases, sampled at
    rate_hz. The defaults peak at ~0.3 m/s and ~2 m/s^2 for a marker 150 mm
    from its body's centre: a hand-moved object."""
    from prs_mocap.common.geometry import rotvec_to_matrix

    X = np.asarray(X, float)
    t = np.arange(n_frames) / rate_hz
    out = np.repeat(X[None], n_frames, axis=0)
    for idx in bodies:
        idx = np.asarray(idx)
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        ax = rng.normal(size=3)
        ax /= np.linalg.norm(ax)
        p1, p2 = rng.uniform(0, 2 * np.pi, 2)
        c = X[idx].mean(0)
        for f, tf in enumerate(t):
            R = rotvec_to_matrix(ax * np.radians(angle_deg) * np.sin(2 * np.pi * freq_hz * tf + p1))
            out[f, idx] = (
                (X[idx] - c) @ R.T + c + d * amplitude_mm * np.sin(2 * np.pi * freq_hz * tf + p2)
            )
    return out


def render_markers(
    cam: Camera,
    X: np.ndarray,
    radius_mm: float = 7.0,
    peak: float = 1.0,
    supersample: int = 8,
    edge: float = 0.35,
    extra_discs=(),
) -> np.ndarray:
    """(H, W) float32 radiance of marker spheres X (N,3) mm seen by cam.

    Profile of a disc of apparent radius r (px): peak * (1 - (rho/r)^2)^edge,
    averaged over supersample^2 sub-pixel samples (anti-aliasing). Nearer
    markers occlude farther ones (painter's order). extra_discs: (x, y, r_px,
    peak) stray discs in pixels (glints, other strobes).
    """
    img = np.zeros((cam.height, cam.width), np.float32)
    X = np.asarray(X, float).reshape(-1, 3)
    uv = cam.project(X)
    depth = cam.to_camera(X)[:, 2]
    fx = cam.K[0, 0]
    items = [
        (depth[i], uv[i, 0], uv[i, 1], fx * radius_mm / depth[i], peak)
        for i in range(len(X))
        if depth[i] > 0
    ]
    items += [(np.inf, x, y, r, p) for (x, y, r, p) in extra_discs]
    items.sort(key=lambda t: -t[0])  # far first, near overwrite
    s = supersample
    off = (np.arange(s) + 0.5) / s - 0.5
    for _, u, v, r, pk in items:
        if not np.isfinite(u):
            continue
        x0, x1 = int(np.floor(u - r - 1)), int(np.ceil(u + r + 1))
        y0, y1 = int(np.floor(v - r - 1)), int(np.ceil(v + r + 1))
        x0c, x1c = max(x0, 0), min(x1, cam.width - 1)
        y0c, y1c = max(y0, 0), min(y1, cam.height - 1)
        if x0c > x1c or y0c > y1c:
            continue
        px = np.arange(x0c, x1c + 1)[None, :, None, None] + off[None, None, None, :]
        py = np.arange(y0c, y1c + 1)[:, None, None, None] + off[None, None, :, None]
        rho2 = ((px - u) ** 2 + (py - v) ** 2) / (r * r)
        inside = rho2 < 1.0
        val = np.where(inside, pk * np.clip(1.0 - rho2, 0, 1) ** edge, 0.0)
        cov = inside.mean(axis=(2, 3))
        avg = val.mean(axis=(2, 3))
        patch = img[y0c : y1c + 1, x0c : x1c + 1]
        # occlusion: the new (nearer) disc replaces the covered fraction
        patch[:] = (patch * (1 - cov) + avg).astype(np.float32)
    return img
