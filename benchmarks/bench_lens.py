"""Lens distortion rendered by Cycles (FISHEYE_LENS_POLYNOMIAL): centroid accuracy.

    .venv/bin/python benchmarks/bench_lens.py [--runtime bpy|blender|both] [--samples 32]
                                              [--corner-px 4,-4,8,-8]

Renders the markers-only grid of lab/render_check.py (98 markers up to the image
corners, depth 1.7-2.4 m) through one pinhole camera and cameras whose lens
polynomials reproduce Brown lenses of the given corner distortions (px; + is
pincushion, - barrel; principal point shifted 2.6, -2.0 px), all in one job, and
prints per camera the isolated markers' centroid error against the exact lens
projection (cameras/lens.py): RMS and max over all, RMS beyond 80 % of the image
half-diagonal, and what a pinhole model would be off there (the lens' bend).
Also the residual of the best OpenCV (k1, k2, k3) fit of each lens over the image.
Target: 0.015 px RMS, the corners included, in both runtimes.
"""

import argparse
import copy
import os
import tempfile

import numpy as np

from prs_mocap.cameras.lens import PolynomialLens, odd_polynomial, opencv_fit

from prs_mocap.lab.render_check import (
    grid_job,
    load_truth_cameras,
    match_markers,
    project,
    read_exr,
)

from _common import run_render_job

W, H = 659, 493  # the grid job's image (px) and camera: 12 mm lens, 6.5241 mm sensor width
PIXEL_MM = 6.5241 / W
F_PX = 12.0 / PIXEL_MM
HALF_DIAG = np.hypot(W / 2, H / 2)
SHIFT = (0.004, -0.003)  # principal point 2.6 px left, 2.0 px up of the centre


def job_for(run_dir, corners, samples):
    job = grid_job(run_dir)
    job["samples"] = samples
    job["write_visibility"] = False
    base = job["cameras"][0]
    names = ["pinhole"]
    pin = copy.deepcopy(base)
    pin["name"] = "pinhole"
    job["cameras"].append(pin)
    for c in corners:
        cam = copy.deepcopy(base)
        name = "corner%+g" % c
        poly = odd_polynomial(F_PX, c, HALF_DIAG, PIXEL_MM)
        cam.update(
            name=name, shift_x=SHIFT[0], shift_y=SHIFT[1], lens={"polynomial": poly.tolist()}
        )
        job["cameras"].append(cam)
        names.append(name)
    job["captures"][0]["cameras"] = names
    return job, names


def measure(run_dir, job, names):
    cams = load_truth_cameras(os.path.join(run_dir, "truth", "cameras.json"))
    mk = {m["label"]: np.array(m["position_mm"]) for m in job["markers"]}
    rows = []
    for name in names:
        cam = cams[name]
        img = read_exr(os.path.join(run_dir, "renders", "grid", name + ".exr"))
        errs, _ = match_markers(img, cam, mk)
        labels = sorted(errs)
        e = np.array([errs[k] for k in labels])
        r = np.hypot(e[:, 0], e[:, 1])
        X = [mk[k] for k in labels]
        uv, _ = project(cam, X)
        c = cam["lens"]["principal_point_px"] if "lens" in cam else [cam["K"][0][2], cam["K"][1][2]]
        outer = np.hypot(uv[:, 0] - c[0], uv[:, 1] - c[1]) > 0.8 * HALF_DIAG
        pin, _ = project({k: v for k, v in cam.items() if k != "lens"}, X)
        bend = np.hypot(*(uv - pin).T)
        fit = "-"
        if "lens" in cam:
            L = PolynomialLens(np.asarray(cam["lens"]["polynomial"]), cam["lens"]["pixel_mm"], *c)
            _, _, f = opencv_fit(L, W, H)
            fit = "%.4f / %.4f" % (f["rms_px"], f["max_px"])
        rows.append(
            (
                name,
                len(r),
                np.sqrt(np.mean(r**2)),
                r.max(),
                int(outer.sum()),
                np.sqrt(np.mean(r[outer] ** 2)),
                bend[outer].max(),
                fit,
            )
        )
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runtime", default="both", choices=["bpy", "blender", "both"])
    ap.add_argument("--samples", type=int, default=32)
    ap.add_argument("--corner-px", default="4,-4,8,-8")
    a = ap.parse_args()
    corners = [float(x) for x in a.corner_px.split(",")]
    for runtime in ["bpy", "blender"] if a.runtime == "both" else [a.runtime]:
        with tempfile.TemporaryDirectory() as d:
            job, names = job_for(os.path.join(d, "RUN"), corners, a.samples)
            run_render_job(runtime, job, d)
            rows = measure(os.path.join(d, "RUN"), job, names)
        print("\n%s, %d samples: centroid error vs exact projection (px)" % (runtime, a.samples))
        print(
            "%-12s %7s %8s %8s %7s %10s %10s  %s"
            % (
                "camera",
                "markers",
                "RMS",
                "max",
                ">80%",
                "RMS >80%",
                "bend >80%",
                "OpenCV fit RMS / max",
            )
        )
        for n, k, rms, mx, no, rmso, bend, fit in rows:
            print(
                "%-12s %7d %8.4f %8.4f %7d %10.4f %10.2f  %s" % (n, k, rms, mx, no, rmso, bend, fit)
            )


if __name__ == "__main__":
    main()
