"""The lens that Cycles renders: Blender's FISHEYE_LENS_POLYNOMIAL camera (numpy only).

Cycles maps the sensor position of a pixel (mm from the sensor centre, radius r)
to a ray at angle theta from the optical axis, in the plane of that position:

    theta(r) = -(k0 + k1 r + k2 r^2 + k3 r^3 + k4 r^4)      (rad, r in mm)

(negated coefficients: with theta(r)'s own fit the image is point-mirrored;
tests/test_lens_render.py checks the convention on renders).  So the exact
projection of a camera-frame point (OpenCV axes: x right, y down, z forward) is

    theta = atan2(|(x, y)|, z);  r = theta^-1(theta);  pixel = c + (r / pixel_mm) (x, y) / |(x, y)|

with c the principal point (px, pixel centres on integers).  A scene's lens is
odd (``odd_polynomial``: theta = r / f + b r^3, k0 = k2 = k4 = 0), with the focal
length exact on the axis and a given radial displacement at the image corner:
a lens symmetric about its axis maps -theta to -r, so r(theta) is odd, and
OpenCV's radial model (odd in tan(theta)) follows it to ~1e-4 px with k1, k2, k3
and ~0.001 px with k1, k2.  Even terms bend the image in a way no OpenCV model
can follow: a quartic fitted to a Brown k1 lens left 0.001-0.002 px RMS that
does not average out, and a camera calibration from perfect wand and L-frame
images of it came out 0.0031 deg and 0.010 mm off in the world frame.  The OpenCV
model closest to a polynomial over the image is ``opencv_fit``.  Coefficients are
rounded to float32, the precision Cycles keeps, so the polynomial here IS the
rendered one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_COEFF = 5


def theta_of_r(coeffs: np.ndarray, r_mm: np.ndarray) -> np.ndarray:
    """Ray angle (rad) of sensor radius r (mm) for Blender coefficients k0..k4."""
    k = np.asarray(coeffs, float)
    return -(k[0] + r_mm * (k[1] + r_mm * (k[2] + r_mm * (k[3] + r_mm * k[4]))))


def r_of_theta(coeffs: np.ndarray, theta: np.ndarray, iterations: int = 30) -> np.ndarray:
    """Sensor radius (mm) of ray angle theta (rad): Newton on theta_of_r, on the branch
    where it grows.  Rays beyond the largest angle the polynomial reaches (an odd
    cubic with k3 > 0 turns at 35-46 deg for the scenes' lenses) get a radius far
    outside any sensor (1e6 mm), not another root (which could fall inside the image)."""
    k = np.asarray(coeffs, float)
    theta = np.asarray(theta, float)
    d = np.polynomial.polynomial.polyroots([-k[1], -2 * k[2], -3 * k[3], -4 * k[4]])
    d = np.real(d[(np.abs(np.imag(d)) < 1e-12) & (np.real(d) > 0)])
    r_turn = float(d.min()) if d.size else np.inf
    th_max = float(theta_of_r(k, r_turn)) if np.isfinite(r_turn) else np.inf
    r = np.minimum(theta / -k[1], 0.999 * r_turn)
    for _ in range(iterations):
        f = theta_of_r(k, r) - theta
        df = -(k[1] + r * (2 * k[2] + r * (3 * k[3] + r * 4 * k[4])))
        step = f / df
        r = np.clip(r - step, 0.0, r_turn)
        if np.nanmax(np.abs(step), initial=0.0) < 1e-13:
            break
    return np.where(theta < th_max, r, 1e6)


def odd_polynomial(
    f_px: float, corner_px: float, r_corner_px: float, pixel_mm: float
) -> np.ndarray:
    """Blender coefficients (k0..k4, float32-exact; k1 and k3 only) of the odd lens
    theta(r) = r / f + b r^3 whose radial displacement r - f tan(theta(r)) at the
    sensor radius r_corner_px is corner_px (px; + outward: pincushion, - inward: barrel)."""
    f_mm, r_mm = f_px * pixel_mm, r_corner_px * pixel_mm
    theta_c = np.arctan((r_corner_px - corner_px) / f_px)
    b = (theta_c - r_mm / f_mm) / r_mm**3
    return np.array([0.0, -1.0 / f_mm, 0.0, -b, 0.0]).astype(np.float32).astype(float)


@dataclass(frozen=True)
class PolynomialLens:
    """A rendered lens: Blender coefficients, pixel pitch (mm), principal point (px)."""

    coeffs: np.ndarray
    pixel_mm: float
    cx: float
    cy: float

    def project_camera(self, Xc: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) mm (OpenCV axes) -> pixels (N, 2); NaN behind the camera."""
        Xc = np.asarray(Xc, float).reshape(-1, 3)
        rho = np.hypot(Xc[:, 0], Xc[:, 1])
        theta = np.arctan2(rho, Xc[:, 2])
        r_px = r_of_theta(self.coeffs, theta) / self.pixel_mm
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.where(rho > 0, r_px / np.where(rho > 0, rho, 1.0), 0.0)
        uv = np.stack([self.cx + s * Xc[:, 0], self.cy + s * Xc[:, 1]], axis=1)
        uv[Xc[:, 2] <= 0] = np.nan
        return uv

    def normalized(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) -> undistorted normalised coordinates (N, 2) (x/z, y/z of the ray)."""
        uv = np.asarray(uv, float).reshape(-1, 2)
        d = uv - [self.cx, self.cy]
        r_px = np.hypot(d[:, 0], d[:, 1])
        tan_t = np.tan(theta_of_r(self.coeffs, r_px * self.pixel_mm))
        s = np.where(r_px > 0, tan_t / np.where(r_px > 0, r_px, 1.0), 0.0)
        return d * s[:, None]


def image_grid(width: int, height: int, n: int = 41) -> np.ndarray:
    """(n * m, 2) pixel centres on a grid covering the whole image, corners included."""
    m = max(2, int(round(n * height / width)))
    u, v = np.meshgrid(np.linspace(0, width - 1, n), np.linspace(0, height - 1, m))
    return np.stack([u.ravel(), v.ravel()], axis=1)


def opencv_fit(
    lens: PolynomialLens, width: int, height: int
) -> tuple[np.ndarray, np.ndarray, dict]:
    """The OpenCV camera closest to the lens over the image: K (principal point kept,
    fx = fy) and dist (k1, k2, 0, 0, k3), by linear least squares of the radius
    r_px = f t (1 + k1 t^2 + k2 t^4 + k3 t^6), t = tan(theta), over ``image_grid``.
    Returns K, dist and the fit's residual {rms_px, max_px} over that grid."""
    uv = image_grid(width, height)
    xn = lens.normalized(uv)
    t = np.hypot(xn[:, 0], xn[:, 1])
    r = np.hypot(uv[:, 0] - lens.cx, uv[:, 1] - lens.cy)
    A = np.stack([t, t**3, t**5, t**7], axis=1)
    a, *_ = np.linalg.lstsq(A, r, rcond=None)
    res = A @ a - r
    f = a[0]
    K = np.array([[f, 0.0, lens.cx], [0.0, f, lens.cy], [0.0, 0.0, 1.0]])
    dist = np.array([a[1] / f, a[2] / f, 0.0, 0.0, a[3] / f])
    return (
        K,
        dist,
        {
            "rms_px": float(np.sqrt(np.mean(res**2))),
            "max_px": float(np.abs(res).max()),
            "grid_points": int(len(uv)),
        },
    )
