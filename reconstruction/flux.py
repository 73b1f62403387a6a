"""Photometric consistency of a marker's views: find the partly hidden ones.

A retroreflective sphere lit by the camera's own strobe has an image whose
total flux (sum of the pixel values over the blob) follows from geometry alone:

    flux ~ gain_c * L * Omega * f^2 / cos^3(theta) ~ gain_c / (d^4 cos^3(theta))

with L ~ 1/d^2 the retroreflected radiance (the strobe's irradiance falls with
the square of the distance d, mm), Omega ~ R^2/d^2 the sphere's solid angle,
f^2 / cos^3(theta) the image area per unit solid angle at the field angle theta
(angle between the ray and the optical axis), and gain_c the camera's strobe
and sensor gain. So flux * d^4 * cos^3(theta) is one constant per camera times
one per marker. A view where a body, a stem or the image border covers part of
the sphere loses flux, and one where a neighbour's light enters the window
gains it. Either way its centroid is off by hundredths to tenths of a pixel while
the reprojection gate cannot tell it from noise. On the rendered default scene
the unoccluded views of one marker agree to 0.44 % RMS (0.5th to 99.5th
percentile 0.993 to 1.03); views whose centroid is off by more than 0.04 px
mostly miss by 2 to 20 %.
"""

from __future__ import annotations

import numpy as np

__all__ = ["window_flux", "flux_outliers"]


def window_flux(image: np.ndarray, xy: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Sum of image (H, W) over the disc of radius[k] px about xy[k] (px, pixel
    centres on integers), for n blobs; NaN where the disc leaves the image."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    radius = np.broadcast_to(np.asarray(radius, float), (len(xy),))
    H, W = image.shape
    out = np.full(len(xy), np.nan)
    for k, ((u, v), r) in enumerate(zip(xy, radius)):
        if not (np.isfinite(u) and np.isfinite(v) and np.isfinite(r)):
            continue
        x0, x1 = int(np.floor(u - r)), int(np.ceil(u + r))
        y0, y1 = int(np.floor(v - r)), int(np.ceil(v + r))
        if x0 < 0 or y0 < 0 or x1 >= W or y1 >= H:
            continue
        yy, xx = np.mgrid[y0 : y1 + 1, x0 : x1 + 1]
        inside = (xx - u) ** 2 + (yy - v) ** 2 <= r * r
        out[k] = float(image[y0 : y1 + 1, x0 : x1 + 1][inside].sum())
    return out


def flux_outliers(
    flux: np.ndarray,
    dist_mm: np.ndarray,
    cos_theta: np.ndarray,
    tol: float,
    min_views: int = 3,
    polish: int = 3,
) -> np.ndarray:
    """(C, P) bool: views whose normalised flux disagrees with the marker's other views.

    flux, dist_mm, cos_theta: (C, P), NaN where camera c has no view of point p.
    n = log(flux d^4 cos^3 theta) is split by a median polish into a camera
    term (strobe and sensor gain) and a point term (the marker's brightness);
    a view is an outlier when its residual exceeds tol (relative, e.g. 0.015).
    Per point the worst view is dropped first, and the point is judged while it
    has at least min_views views (with two, the odd one cannot be told).
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.log(flux * dist_mm**4 * cos_theta**3)
    n = np.where(np.isfinite(n), n, np.nan)
    C, P = n.shape
    cam = np.zeros(C)
    has = np.isfinite(n)
    for _ in range(polish):
        pt = _nanmedian(n - cam[:, None], axis=0)
        cam = np.nan_to_num(_nanmedian(n - pt[None, :], axis=1))
    out = np.zeros((C, P), bool)
    r = n - cam[:, None]
    for p in range(P):
        live = np.flatnonzero(has[:, p])
        while live.size >= min_views:
            dev = np.abs(r[live, p] - np.median(r[live, p]))
            k = int(np.argmax(dev))
            if dev[k] <= tol:
                break
            out[live[k], p] = True
            live = np.delete(live, k)
    return out


def _nanmedian(a: np.ndarray, axis: int) -> np.ndarray:
    """np.nanmedian without the all-NaN warning (all-NaN slices give NaN)."""
    ok = np.isfinite(a).any(axis=axis)
    out = np.full(ok.shape, np.nan)
    if ok.any():
        sl = np.compress(ok, a, axis=1 - axis)
        out[ok] = np.nanmedian(sl, axis=axis)
    return out
