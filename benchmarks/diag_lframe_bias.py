"""Diagnostic (evaluation side: reads RUN/truth): where the L-frame's height bias comes from.

Per camera and marker of a static capture (default ``lframe``), the image residual
(centroid - exact rendered projection of the truth marker centre, px) of

- ``ideal``: a perfect sphere ray-traced here through the exact lens
  (prs_mocap.cameras.lens.PolynomialLens), radiance |cos| / d^2 as blender/materials.py, on a
  fine subpixel grid: the physics, the sphere's perspective eccentricity included;
- ``raw``: the render's radiance-weighted centroid (pixels > 0.01: the IR-dark
  parts' ~0.001 left out), isolated markers only;
- ``clean``: the blob detector on the noise-free sensor image (SensorModel.expected);
- ``noisy``: the pipeline's measurement (mean centroid over the [sensor] frames);

each split into its component along the image of the world's -z at the marker
("down", px) and the rest.  Then the capture's markers triangulated with the
truth cameras from each centroid set: the mean 3D error (mm), z in particular.

Default vandriel2009 run (40 views): down +0.00028 (ideal), +0.00159 (raw: raw - ideal
+0.00131 +- 0.00029 px SE), +0.00131 (clean), +0.00194 px (noisy); L-frame markers' z
with the truth cameras -0.00065, -0.00372, -0.0029, -0.00453 mm.  L-frame-only
re-renders (the run's calib_lframe.json with one change): no bar +0.00086 (the
bar's IR reflectance, 0.0008, adds to the rim on its side), no stem +0.00129,
marker upside down +0.00129, a 192x96 sphere mesh +0.00173, seed 77 +0.00133.

Run: .venv/bin/python benchmarks/diag_lframe_bias.py RUN [--capture lframe] [--per-view]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from prs_mocap.reconstruction.blobs import detect_blobs  # noqa: E402
from prs_mocap.cameras.model import load_cameras  # noqa: E402
from prs_mocap.reconstruction.capture import ReconConfig, link_blobs, sensor_and_blobs  # noqa: E402
from prs_mocap.reconstruction.exr import read_render  # noqa: E402
from prs_mocap.reconstruction.sensor import frame_rng  # noqa: E402
from prs_mocap.rig.design import load_run_design  # noqa: E402
from prs_mocap.cameras.lens import PolynomialLens  # noqa: E402


class TruthCam:
    """The exact rendered projection of one truth camera (world mm -> px)."""

    def __init__(self, d: dict):
        self.name, self.W, self.H = d["name"], d["width"], d["height"]
        self.R, self.t = np.array(d["R"], float), np.array(d["t"], float)
        lens = d["lens"]
        self.lens = PolynomialLens(
            np.array(lens["polynomial"], float), lens["pixel_mm"], *lens["principal_point_px"]
        )
        self.C = -self.R.T @ self.t

    def project(self, X: np.ndarray) -> np.ndarray:
        return self.lens.project_camera(np.asarray(X, float).reshape(-1, 3) @ self.R.T + self.t)

    def rays(self, uv: np.ndarray) -> np.ndarray:
        """Unit world directions (N, 3) of pixels (N, 2)."""
        xn = self.lens.normalized(uv)
        d = np.hstack([xn, np.ones((len(xn), 1))]) @ self.R  # R^T d_cam
        return d / np.linalg.norm(d, axis=1, keepdims=True)


def ideal_centroid(cam: TruthCam, centre: np.ndarray, radius_mm: float, ss: int = 24) -> np.ndarray:
    """(2,) px: the radiance-weighted centroid of one perfect sphere (marker material:
    |cos| / d^2) ray-traced through the exact lens on an ss x ss subpixel grid: what a
    centroid of the render converges to without pixels, filter and sensor (the
    sphere's perspective eccentricity included)."""
    uv0 = cam.project(centre)[0]
    D = np.linalg.norm(centre - cam.C)
    r_px = 1.2 * radius_mm / D / (abs(cam.lens.coeffs[1]) * cam.lens.pixel_mm) + 2  # theta ~ -k1 r
    g = (np.arange(-int(np.ceil(r_px)) * ss, int(np.ceil(r_px)) * ss) + 0.5) / ss
    U, V = np.meshgrid(uv0[0] + g, uv0[1] + g)
    uv = np.stack([U.ravel(), V.ravel()], 1)
    d = cam.rays(uv)
    oc = cam.C - centre
    b = d @ oc
    disc = b**2 - (oc @ oc - radius_mm**2)
    hit = disc > 0
    s = -b - np.sqrt(np.where(hit, disc, 0.0))
    N = (cam.C + s[:, None] * d - centre) / radius_mm
    L = np.where(hit, np.abs(np.einsum("ij,ij->i", N, d)) / np.maximum(s, 1e-9) ** 2, 0.0)
    return (L[:, None] * uv).sum(0) / L.sum()


def raw_centroid(img: np.ndarray, uv: np.ndarray, half: int = 9, floor: float = 0.01) -> np.ndarray:
    """(2,) px: radiance-weighted centroid of the render around uv, pixels above ``floor``
    (radiance; the IR-dark parts' ~0.001 left out); NaN near the image edge."""
    u, v = np.round(uv).astype(int)
    H, W = img.shape
    if not (half <= u < W - half and half <= v < H - half):
        return np.full(2, np.nan)
    sl = (slice(v - half, v + half + 1), slice(u - half, u + half + 1))
    a = np.where(img[sl] > floor, img[sl], 0.0).astype(float)
    yy, xx = np.mgrid[sl]
    return np.array([(a * xx).sum(), (a * yy).sum()]) / a.sum()


def mean_centroids(img: np.ndarray, sensor, bcfg, floor, rng) -> np.ndarray:
    """The pipeline's static-capture measurement: mean linked centroid over the sensor frames."""
    fb = []
    pix = sensor.simulated_pixels(img, floor)
    for fr in sensor.iter_frames(img, rng, floor=floor, pixels=pix):
        b = detect_blobs(fr, bcfg, candidates=pix)
        fb.append(b.select(b.valid))
    st = ReconConfig()
    xy, _, _ = link_blobs(fb, st.link_px, st.min_presence)
    with np.errstate(invalid="ignore"):
        return np.nanmean(xy, axis=0) if xy.shape[1] else np.zeros((0, 2))


def clean_centroids(img: np.ndarray, sensor, bcfg) -> np.ndarray:
    b = detect_blobs(sensor.expected(img), bcfg)
    return b.xy[b.valid]


def nearest(pts: np.ndarray, uv: np.ndarray, tol: float = 1.5) -> np.ndarray:
    if not len(pts):
        return np.full(2, np.nan)
    d = np.linalg.norm(pts - uv, axis=1)
    j = int(np.argmin(d))
    return pts[j] if d[j] < tol else np.full(2, np.nan)


def triangulate(cams: list[TruthCam], uv: dict[str, np.ndarray]) -> np.ndarray:
    """Least-squares ray intersection (mm) of the views {cam: px} through the exact lenses."""
    A, b = np.zeros((3, 3)), np.zeros(3)
    for c in cams:
        if c.name not in uv or not np.all(np.isfinite(uv[c.name])):
            continue
        d = c.rays(uv[c.name][None])[0]
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ c.C
    return np.linalg.solve(A, b)


def refine(
    cams: list[TruthCam], uv: dict[str, np.ndarray], X0: np.ndarray, it: int = 5
) -> np.ndarray:
    """Gauss-Newton on the image residuals (px) from X0 (the reprojection-error optimum)."""
    X = X0.copy()
    for _ in range(it):
        J, r = [], []
        for c in cams:
            if c.name not in uv or not np.all(np.isfinite(uv[c.name])):
                continue
            p0 = c.project(X)[0]
            Jc = np.stack([(c.project(X + h)[0] - p0) / 1e-4 for h in np.eye(3) * 1e-4], 1)
            J.append(Jc)
            r.append(uv[c.name] - p0)
        J, r = np.vstack(J), np.concatenate(r)
        X = X + np.linalg.lstsq(J, r, rcond=None)[0]
    return X


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--capture", default="lframe")
    ap.add_argument("--per-view", action="store_true")
    ap.add_argument(
        "--isolated-px",
        type=int,
        default=9,
        help="raw centroid window half-width (px); "
        "markers nearer than twice it to another are left out of 'raw'",
    )
    ap.add_argument(
        "--no-noisy", action="store_true", help="skip the 120-frame noisy measurement (slow)"
    )
    a = ap.parse_args(argv)
    run = a.run
    scene = load_run_design(run).scene
    sensor, bcfg = sensor_and_blobs(scene)
    floor = bcfg.frame_floor()
    cams = [TruthCam(d) for d in json.loads((run / "truth" / "cameras.json").read_text())]
    truth = {
        k: np.array(v, float)
        for k, v in json.loads((run / "truth" / "markers" / f"{a.capture}.json").read_text())[
            "markers"
        ].items()
    }
    vis = json.loads((run / "truth" / "visibility" / f"{a.capture}.json").read_text())["cameras"]
    jobs = [json.loads(p.read_text()) for p in sorted((run / "jobs").glob("*.json"))]
    diam = next(
        j["marker"]["diameter_mm"] for j in jobs if any(c["id"] == a.capture for c in j["captures"])
    )
    R = diam / 2
    kinds = ["ideal", "raw", "clean"] + ([] if a.no_noisy else ["noisy"])
    res = {k: {} for k in kinds}  # kind -> (cam, label) -> residual px
    down = {}
    for c in cams:
        img = read_render(run, a.capture, c.name)
        sets = {"clean": clean_centroids(img, sensor, bcfg)}
        allp = c.project(np.array(list(truth.values())))
        if not a.no_noisy:
            sets["noisy"] = mean_centroids(
                img, sensor, bcfg, floor, frame_rng(scene.seed, a.capture, c.name)
            )
        for lab in vis.get(c.name, []):
            X = truth[lab]
            uv = c.project(X)[0]
            dz = c.project(X - [0, 0, 1.0])[0] - uv
            down[(c.name, lab)] = dz / np.linalg.norm(dz)
            res["ideal"][(c.name, lab)] = ideal_centroid(c, X, R) - uv
            lone = (
                np.sort(np.linalg.norm(allp - uv, axis=1))[1] > 2 * a.isolated_px
                if len(allp) > 1
                else True
            )
            res["raw"][(c.name, lab)] = (
                raw_centroid(img, uv, a.isolated_px) - uv if lone else np.full(2, np.nan)
            )
            for k, pts in sets.items():
                res[k][(c.name, lab)] = nearest(pts, uv) - uv
    print(f"run {run}, capture {a.capture}: {len(down)} views, marker diameter {diam:g} mm")
    print(
        f"{'kind':<6} {'views':>5} {'mean down px':>12} {'sd down':>8} {'mean across':>11} {'rms |r| px':>10}"
    )
    for k in kinds:
        keys = [q for q in down if np.all(np.isfinite(res[k][q]))]
        r = np.array([res[k][q] for q in keys])
        dn = np.array([res[k][q] @ down[q] for q in keys])
        ac = np.array([res[k][q] @ [-down[q][1], down[q][0]] for q in keys])
        print(
            f"{k:<6} {len(keys):>5} {dn.mean():>+12.5f} {dn.std():>8.5f} {ac.mean():>+11.5f} "
            f"{np.sqrt((r**2).sum(1).mean()):>10.5f}"
        )
    keys = [q for q in down if all(np.all(np.isfinite(res[k][q])) for k in kinds)]
    if keys:
        for k1, k2 in [
            p for p in (("raw", "ideal"), ("clean", "raw"), ("noisy", "clean")) if p[0] in kinds
        ]:
            dd = np.array([(res[k1][q] - res[k2][q]) @ down[q] for q in keys])
            print(
                f"{k1} - {k2}: down {dd.mean():+.5f} +- {dd.std() / np.sqrt(len(dd)):.5f} px (SE)"
            )
    if a.per_view:
        for q in down:
            print(
                f"  {q[0]} {q[1]:<12} "
                + "  ".join(
                    f"{k} {res[k][q][0]:+.4f},{res[k][q][1]:+.4f} (down {res[k][q] @ down[q]:+.4f})"
                    for k in kinds
                )
            )
    print("triangulated with the truth cameras (exact lenses), error mean over markers (mm):")
    for k in kinds:
        E = []
        for lab, X in truth.items():
            # the exact projection moved by the measured residual (the same for each centroid set)
            uv = {
                c.name: c.project(X)[0] + r
                for c in cams
                if np.all(np.isfinite(r := res[k].get((c.name, lab), np.full(2, np.nan))))
            }
            if len(uv) < 2:
                continue
            E.append(refine(cams, uv, triangulate(cams, uv)) - X)
        E = np.array(E)
        print(
            f"  {k:<6} mean {np.round(E.mean(0), 5).tolist()}  rms {np.sqrt((E**2).sum(1).mean()):.5f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
