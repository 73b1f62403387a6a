"""The paper's precision study: per-marker variation of a static marker set
over the 120 frames of one capture, eight-camera ring (scenes/vandriel2009.toml)
against the three-camera Cartesian set-up (scenes/cartesian3.toml).

Synthetic (default, fast): the scene's nominal cameras, the as-built marker
positions of capture phase1.3 drawn as anti-aliased discs by
reconstruction/synthetic.py (no manipulator bodies, so no occlusion), then the
real reconstruction chain (the scene's sensor noise, 120 frames, blobs,
correspondence, triangulation per frame, labelling with the design priors).

Renders (--run RUN ...): the same numbers from Blender renders of a run made with
    prs-mocap render SCENE --out RUN --captures phase1.3
(reconstructed here with the truth cameras, like `prs-mocap reconstruct RUN
--cameras truth`, keeping the per-frame points that the JSON does not store).

Per marker and axis: std over the frames (mm) and peak-to-peak range (max - min,
mm); the paper quotes +-0.2 mm (a half-range) for its eight-camera Vicon.

    .venv/bin/python benchmarks/bench_precision.py [--run RUN ...] [--capture phase1.3]
        [--per-marker] [--no-synthetic]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from prs_mocap.cameras.model import load_cameras
from prs_mocap.lab.jobs import Lab, nominal_camera
from prs_mocap.reconstruction.capture import reconstruct_capture
from prs_mocap.reconstruction.synthetic import render_markers
from prs_mocap.rig.bodies import body_transforms
from prs_mocap.rig.kinematics import forward
from prs_mocap.rig.scene import load_scene
from prs_mocap.stages.reconstruct import camera_file, make_masks, sensor_and_blobs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SCENES = ("scenes/vandriel2009.toml", "scenes/cartesian3.toml")


def _inputs(scene, lab, cap):
    d = lab.design
    nominal = d.markers.world(
        body_transforms(d.geometry, cap.q, forward(d.geometry, cap.q, check=False))
    )
    return d.templates(), dict(zip(d.markers.labels, nominal))


def synthetic(scene_path: str, capture: str):
    scene = load_scene(os.path.join(ROOT, scene_path))
    lab = Lab.from_scene(scene)
    cap = lab.capture(capture)
    cams = [nominal_camera(spec, scene) for spec in scene.cameras.camera]
    X = lab.markers.world(lab.transforms(cap))
    radius = scene.markers.diameter_mm / 2
    images = {c.name: render_markers(c, X, radius_mm=radius) for c in cams}
    sensor, blob_cfg = sensor_and_blobs(scene)
    templates, priors = _inputs(scene, lab, cap)
    res = reconstruct_capture(
        images, cams, sensor, blob_cfg, None, templates, priors, seed=scene.seed, capture=cap.id
    )
    truth = dict(zip(lab.markers.labels, X))
    return (
        scene.name if hasattr(scene, "name") else Path(scene_path).stem,
        len(cams),
        res,
        truth,
        len(X),
    )


def rendered(run: str, capture: str):
    from prs_mocap.reconstruction.exr import ExrError, read_render

    run = Path(run)
    scene = load_scene(run / "scene.toml")
    lab = Lab.from_scene(scene)
    cap = lab.capture(capture)
    cams = load_cameras(camera_file(run, "truth"))
    sensor, blob_cfg = sensor_and_blobs(scene)
    masks = make_masks(run, cams, sensor, blob_cfg, scene.seed)
    images = {}
    for c in cams:
        try:
            images[c.name] = read_render(run, cap.id, c.name)
        except ExrError as e:
            print(f"  warning: {e}")
    templates, priors = _inputs(scene, lab, cap)
    res = reconstruct_capture(
        images, cams, sensor, blob_cfg, masks, templates, priors, seed=scene.seed, capture=cap.id
    )
    X = lab.markers.world(lab.transforms(cap))
    return f"{run} (renders)", len(cams), res, dict(zip(lab.markers.labels, X)), len(X)


def table(name, n_cams, res, truth, n_markers, per_marker=False):
    """Prints the labelled markers' per-axis std and range over the frames (mm) and their
    mean's error against truth; returns (std, range, max |dev|), each (markers, 3) mm."""
    idx = {lb: res.markers[lb] for lb in res.markers}
    # labelled markers -> their rows in per_frame
    pts = res.points
    rows = {}
    for lb, m in idx.items():
        i = int(np.argmin(np.linalg.norm(pts - np.asarray(m["xyz"]), axis=1)))
        rows[lb] = res.per_frame[:, i]  # (F,3)
    if not rows:
        print(f"{name}: no labelled markers")
        return None
    std = np.array([np.nanstd(v, axis=0, ddof=1) for v in rows.values()])  # (P,3)
    ptp = np.array([np.nanmax(v, axis=0) - np.nanmin(v, axis=0) for v in rows.values()])
    half = np.array([np.nanmax(np.abs(v - np.nanmean(v, axis=0)), axis=0) for v in rows.values()])
    err = np.array([np.linalg.norm(np.nanmean(v, axis=0) - truth[lb]) for lb, v in rows.items()])
    nv = np.array([idx[lb]["n_views"] for lb in rows])
    print(
        f"\n{name}: {n_cams} cameras, {len(rows)}/{n_markers} markers labelled, {res.frames} "
        f"frames, views per marker {nv.min()}-{nv.max()} (median {np.median(nv):.0f})"
    )
    print(f"  {'':22s} {'x':>7s} {'y':>7s} {'z':>7s}   (mm)")
    print(f"  {'std, mean of markers':22s} " + " ".join(f"{v:7.3f}" for v in std.mean(0)))
    print(f"  {'std, worst marker':22s} " + " ".join(f"{v:7.3f}" for v in std.max(0)))
    print(f"  {'range, mean (max-min)':22s} " + " ".join(f"{v:7.3f}" for v in ptp.mean(0)))
    print(f"  {'range, worst (max-min)':22s} " + " ".join(f"{v:7.3f}" for v in ptp.max(0)))
    print(f"  {'max |dev| from mean':22s} " + " ".join(f"{v:7.3f}" for v in half.max(0)))
    print(
        f"  120-frame mean vs truth: RMS {np.sqrt(np.mean(err**2)):.3f} mm, max {err.max():.3f} "
        f"mm; markers with max |dev| <= 0.2 mm on every axis: {(half.max(1) <= 0.2).sum()}/"
        f"{len(rows)}"
    )
    if per_marker:
        cols = ("std x", "std y", "std z", "rng x", "rng y", "rng z")
        print(f"  {'marker':14s} {'views':>5s} " + " ".join(f"{c:>7s}" for c in cols))
        for (lb, _), s, r, v in zip(rows.items(), std, ptp, nv):
            print(
                f"  {lb:14s} {v:5d} "
                + " ".join(f"{x:7.3f}" for x in s)
                + " "
                + " ".join(f"{x:7.3f}" for x in r)
            )
    return std, ptp, half


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--run", action="append", default=[], help="a rendered run directory (repeatable)"
    )
    ap.add_argument("--capture", default="phase1.3")
    ap.add_argument("--per-marker", action="store_true", help="print every marker")
    ap.add_argument("--no-synthetic", action="store_true")
    a = ap.parse_args(argv)
    if not a.no_synthetic:
        for sp in SCENES:
            t = time.perf_counter()
            r = synthetic(sp, a.capture)
            table(f"{Path(sp).stem} (synthetic images)", *r[1:], per_marker=a.per_marker)
            print(f"  ({time.perf_counter() - t:.1f} s)")
    for run in a.run:
        r = rendered(run, a.capture)
        table(*r, per_marker=a.per_marker)


if __name__ == "__main__":
    main()
