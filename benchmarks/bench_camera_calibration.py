"""Camera calibration of a run against truth: cameras, wand length, marker error.

From a finished run (default runs/default, made by `make run`; made here with
`prs-mocap run scenes/vandriel2009.toml --out RUN` if it does not exist):

1. per camera: centre (mm), orientation (deg), focal (%) and principal point (px)
   errors of RUN/cameras/estimated.json against RUN/truth/cameras.json, and the
   calibration report's reprojection RMS;
2. the wand length on the held-out wand frames (mean +- standard error, RMS,
   RMS over the frames seen by >= 4 cameras);
3. the labelled-marker 3D error of the Phase I and II captures with the
   estimated cameras (the run's reconstruction) and with the truth cameras
   (reconstructed here in a clone of the run that shares its renders), their
   ratio (target <= 1.3), and how much of the estimated-camera error is the
   world frame the L-frame sets (RMS left after the best rigid fit to truth);
4. per camera the model error (estimated vs exact rendered projection over the
   image, at the working distance), principal point and distortion errors, and the
   world frame's error; with --robust-start the same after calibrating the same
   renders from nominal intrinsics 1 % off in focal length and 5 px off in principal
   point.

    .venv/bin/python benchmarks/bench_camera_calibration.py [--run RUN] [--scene S]
        [--robust-start] [--focal-off-pct 1] [--principal-off-px 5]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from prs_mocap.cameras.model import load_cameras
from prs_mocap.common.geometry import umeyama
from prs_mocap.reports.evaluation import (
    camera_errors,
    camera_pose_frame_error,
    manipulator_truth_points,
    working_volume_grid,
    world_frame_error,
)
from prs_mocap.stages.reconstruct import reconstruct_run

ROOT = Path(__file__).resolve().parents[1]


def marker_pairs(run: Path, prefix: str = "phase") -> tuple[np.ndarray, np.ndarray]:
    """Reconstructed and truth positions (mm) of every labelled marker of the captures."""
    X, T = [], []
    for f in sorted((run / "reconstruction").glob(f"{prefix}*.json")):
        rec = json.loads(f.read_text())
        truth = json.loads((run / "truth" / "markers" / f.name).read_text())["markers"]
        for lab, m in rec["markers"].items():
            X.append(m["xyz"])
            T.append(truth[lab])
    return np.array(X), np.array(T)


def rms(e: np.ndarray) -> float:
    return float(np.sqrt((np.linalg.norm(e, axis=1) ** 2).mean()))


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", type=Path, default=ROOT / "runs" / "default")
    ap.add_argument(
        "--scene",
        default=str(ROOT / "scenes" / "vandriel2009.toml"),
        help="scene of the run made when --run does not exist",
    )
    ap.add_argument(
        "--robust-start",
        action="store_true",
        help="also calibrate from nominal intrinsics --focal-off-pct and --principal-off-px off",
    )
    ap.add_argument("--focal-off-pct", type=float, default=1.0)
    ap.add_argument("--principal-off-px", type=float, default=5.0)
    return ap.parse_args(argv)


def print_cameras(est: list, truth: list, rep: dict) -> None:
    """Part 1: each camera's pose and intrinsics errors and reprojection RMS; the maxima."""
    ce = camera_errors(est, truth)
    print(
        f"{'camera':<8} {'frames':>6} {'image px':>9} {'centre mm':>10} {'rot deg':>8} "
        f"{'focal %':>8} {'pp px':>6}"
    )
    for p in rep["cameras"]:
        e = ce[p["camera"]]
        print(
            f"{p['camera']:<8} {p['frames']:>6} {p['image_rms_px']:>9.4f} {e['centre_mm']:>10.3f} "
            f"{e['rotation_deg']:>8.4f} {e['focal_pct']:>8.4f} {e['principal_px']:>6.2f}"
        )
    print(
        f"max: centre {max(v['centre_mm'] for v in ce.values()):.3f} mm (target 1), "
        f"rotation {max(v['rotation_deg'] for v in ce.values()):.4f} deg (0.02), "
        f"focal {max(v['focal_pct'] for v in ce.values()):.4f} % (0.1); "
        f"bundle RMS {rep['bundle']['rms_px']:.4f} px (0.1)"
    )


def print_wand(rep: dict) -> None:
    """Part 2: the wand length on the held-out wand frames."""
    h = rep["wand"].get("held_out")
    if h and h["frames_measured"]:
        print(
            f"held-out wand frames {h['frames_measured']}/{h['frames']}: length error mean "
            f"{h['length_error_mean_mm']:+.4f} +- {h['length_error_sem_mm']:.4f} mm, RMS "
            f"{h['length_error_rms_mm']:.4f} mm; {h['frames_min_views']} frames seen by >= "
            f"{h['min_views']} cameras: RMS {h['length_error_rms_min_views_mm']:.4f} mm "
            "(one noisy frame per wand frame)"
        )


def print_marker_errors(run: Path) -> None:
    """Part 3: labelled-marker 3D error with the estimated and with the truth cameras."""
    with tempfile.TemporaryDirectory(prefix="bench_camcal_") as tmp:
        clone = Path(tmp) / "run"
        clone.mkdir()
        os.symlink(run / "renders", clone / "renders")
        for name in ("truth", "jobs"):
            shutil.copytree(run / name, clone / name)
        for name in ("scene.toml", "design.toml", "plan.json"):
            shutil.copy(run / name, clone / name)
        t0 = time.perf_counter()
        ids = sorted(p.stem for p in (run / "reconstruction").glob("phase*.json"))
        reconstruct_run(clone, "truth", ids, log=lambda m: None)
        dt = time.perf_counter() - t0
        Xt, Tt = marker_pairs(clone)
    Xe, Te = marker_pairs(run)
    r_est, r_tru = rms(Xe - Te), rms(Xt - Tt)
    s, R, t = umeyama(Xe, Te, with_scale=False)
    r_rigid = rms(Xe @ R.T + t - Te)
    ang = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))
    print(
        f"labelled-marker 3D error, Phase I and II ({len(Xe)} markers): estimated cameras "
        f"{r_est:.4f} mm, truth cameras {r_tru:.4f} mm, ratio {r_est / r_tru:.2f} (target 1.3; "
        f"truth-camera reconstruction {dt:.0f} s)"
    )
    print(
        f"  after the best rigid fit to truth: {r_rigid:.4f} mm; the rest is the world frame "
        f"(offset {np.round((Xe - Te).mean(0), 4).tolist()} mm, rotation {ang:.4f} deg)"
    )


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    run = a.run.resolve()
    if not (run / "results" / "evaluation.json").exists():
        print(f"{run}: no finished run; making it (prs-mocap run {a.scene})", flush=True)
        subprocess.run(
            [sys.executable, "-m", "prs_mocap.cli", "run", a.scene, "--out", str(run)],
            cwd=ROOT,
            check=True,
        )
    est, truth = (
        load_cameras(run / "cameras" / "estimated.json"),
        load_cameras(run / "truth" / "cameras.json"),
    )
    rep = json.loads((run / "cameras" / "report.json").read_text())
    truth_dicts = json.loads((run / "truth" / "cameras.json").read_text())
    print(f"run {run}")
    print_model_errors("cameras from the nominal start (the run's)", est, truth, truth_dicts, run)
    print_cameras(est, truth, rep)
    print_wand(rep)
    print_marker_errors(run)
    if a.robust_start:
        robust_start(run, truth, truth_dicts, a.focal_off_pct, a.principal_off_px)
    return 0


def wand_coverage(run: Path, truth_dicts: list) -> dict:
    """Per camera, the grid pixels (prs_mocap.cameras.lens.image_grid) inside the convex hull
    of where the wand markers were imaged (truth projections of every wand frame): the image
    area the wand wave calibrates.  {name: (grid (N, 2), inside (N,) bool)}."""
    import cv2

    from prs_mocap.reports.evaluation import true_projection
    from prs_mocap.cameras.lens import image_grid

    X = np.array(
        [
            v
            for f in sorted((run / "truth" / "markers").glob("wand.*.json"))
            for v in json.loads(f.read_text())["markers"].values()
        ]
    )
    out = {}
    for d in truth_dicts:
        uv = true_projection(d, X)
        W, H = d["width"], d["height"]
        ok = (
            np.isfinite(uv[:, 0])
            & (uv[:, 0] >= 0)
            & (uv[:, 0] <= W - 1)
            & (uv[:, 1] >= 0)
            & (uv[:, 1] <= H - 1)
        )
        hull = cv2.convexHull(uv[ok].astype(np.float32))
        g = image_grid(W, H)
        out[d["name"]] = (
            g,
            np.array([cv2.pointPolygonTest(hull, (float(u), float(v)), False) >= 0 for u, v in g]),
        )
    return out


def print_model_errors(
    title: str, est: list, truth: list, truth_dicts: list, run: Path | None = None
) -> None:
    """Part 4's camera figures: model error over the image (px), centres, orientations, world
    frame; with ``run`` also the model error over the part of the image the wand wave covered."""
    ce = camera_errors(est, truth, truth_dicts)
    wf = (
        world_frame_error(est, truth_dicts, working_volume_grid(manipulator_truth_points(run)))
        if run
        else None
    )
    pf = camera_pose_frame_error(est, truth)
    if run is not None:
        from prs_mocap.reports.evaluation import model_error

        cov = wand_coverage(run, truth_dicts)
        td, tr = {d["name"]: d for d in truth_dicts}, {c.name: c for c in truth}
        for c in est:
            g, inside = cov[c.name]
            ce[c.name]["covered"] = (
                inside.mean(),
                model_error(c, td[c.name], tr[c.name], g[inside])["model_error_px"],
            )
    print(f"{title}:")
    print(
        f"{'camera':<8} {'model rms':>9} {'model max':>9} {'pp px':>6} {'dist max px':>11} "
        f"{'corner true/est px':>19} {'centre mm':>9} {'rot deg':>8}"
        + ("   wand-covered: area, model rms / max" if run is not None else "")
    )
    for n, e in ce.items():
        d = e["distortion_error_px"]
        cov = ""
        if "covered" in e:
            frac, m = e["covered"]
            cov = f"   {100 * frac:4.0f} %, {m['rms']:.4f} / {m['max']:.4f}"
        print(
            f"{n:<8} {e['model_error_px']['rms']:>9.4f} {e['model_error_px']['max']:>9.4f} "
            f"{e['principal_point_error_px']:>6.3f} {d['max']:>11.4f} "
            f"{d['corner_true_px']:>9.3f}/{d['corner_estimated_px']:<9.3f} "
            f"{e['centre_mm']:>9.3f} {e['rotation_deg']:>8.4f}" + cov
        )
    print(
        f"  max: model error RMS {max(e['model_error_px']['rms'] for e in ce.values()):.4f} px "
        "(target 0.05), "
        f"max {max(e['model_error_px']['max'] for e in ce.values()):.4f} px (0.1); centre "
        f"{max(e['centre_mm'] for e in ce.values()):.3f} mm (1); orientation "
        f"{max(e['rotation_deg'] for e in ce.values()):.4f} deg (0.02)"
    )
    if wf is not None:
        print(
            f"  world frame (the working volume triangulated by these cameras, {wf['points']} "
            f"points): origin {wf['origin_mm']:.4f} mm (0.1), rotation {wf['rotation_deg']:.4f} "
            f"deg (0.01), at the volume's centre {wf['offset_at_centre_mm']:.4f} mm; RMS "
            f"{wf['rms_mm']:.4f} mm, "
            f"{wf['rms_after_rigid_fit_mm']:.4f} mm after the rigid fit"
        )
    print(
        f"  (the cameras' poses move together by {pf['origin_mm']:.4f} mm, "
        f"{pf['rotation_deg']:.4f} deg: centre errors along the axes trade off with focal "
        "lengths, not a frame of the measurements)"
    )


def robust_start(run: Path, truth: list, truth_dicts: list, focal_pct: float, pp_px: float) -> None:
    """Calibrate the run's renders again from nominal intrinsics further off: focal x
    (1 + focal_pct/100) and the principal point pp_px away from the image centre
    (alternating directions over the cameras)."""
    from prs_mocap.stages.calibrate_cameras import calibrate_run
    from prs_mocap.cameras.model import Camera
    from prs_mocap.cameras.calibration.wand import nominal_intrinsics
    from prs_mocap.rig.scene import load_scene

    sc = load_scene(run / "scene.toml").cameras
    nominal = []
    for i, c in enumerate(sc.camera):
        n = nominal_intrinsics(c.name, sc.width, sc.height, c.lens_mm, sc.sensor_width_mm)
        K = n.K.copy()
        K[:2, :2] *= 1 + (focal_pct if i % 2 == 0 else -focal_pct) / 100
        a = np.pi / 4 + i * np.pi / 2
        K[:2, 2] += pp_px * np.array([np.cos(a), np.sin(a)])
        nominal.append(Camera(n.name, n.width, n.height, K))
    with tempfile.TemporaryDirectory(prefix="bench_camcal_start_") as tmp:
        clone = Path(tmp) / "run"
        clone.mkdir()
        os.symlink(run / "renders", clone / "renders")
        for name in ("design.toml", "plan.json"):  # what the analysis side reads
            shutil.copy(run / name, clone / name)
        if (run / "reconstruction" / "masks.json").exists():
            (clone / "reconstruction").mkdir()
            shutil.copy(
                run / "reconstruction" / "masks.json", clone / "reconstruction" / "masks.json"
            )
        t0 = time.perf_counter()
        cal = calibrate_run(clone, log=lambda m: None, nominal=nominal)
        dt = time.perf_counter() - t0
    print_model_errors(
        f"cameras from a start {focal_pct:g} % off in focal and {pp_px:g} px off in principal "
        f"point ({dt:.0f} s)",
        cal.cameras,
        truth,
        truth_dicts,
        run,
    )


if __name__ == "__main__":
    raise SystemExit(main())
