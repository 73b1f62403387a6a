"""Camera calibration of a run against truth: the figures of the camera-calibration issue.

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
   ratio (target <= 1.5), and how much of the estimated-camera error is the
   world frame the L-frame sets (RMS left after the best rigid fit to truth).

Run: .venv/bin/python benchmarks/bench_camera_calibration.py [--run RUN]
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.evaluate import camera_errors  # noqa: E402
from pipeline.stage_reconstruct import reconstruct_run  # noqa: E402
from reconstruction.camera import load_cameras  # noqa: E402
from reconstruction.lframe import umeyama  # noqa: E402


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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", type=Path, default=ROOT / "runs" / "default")
    ap.add_argument("--scene", default=str(ROOT / "scenes" / "vandriel2009.toml"),
                    help="scene of the run made when --run does not exist")
    a = ap.parse_args(argv)
    run = a.run.resolve()
    if not (run / "results" / "evaluation.json").exists():
        print(f"{run}: no finished run; making it (prs-mocap run {a.scene})", flush=True)
        subprocess.run([sys.executable, "-m", "pipeline.cli", "run", a.scene, "--out", str(run)], cwd=ROOT, check=True)

    est, truth = load_cameras(run / "cameras" / "estimated.json"), load_cameras(run / "truth" / "cameras.json")
    rep = json.loads((run / "cameras" / "report.json").read_text())
    ce = camera_errors(est, truth)
    print(f"run {run}")
    print(f"{'camera':<8} {'frames':>6} {'image px':>9} {'centre mm':>10} {'rot deg':>8} {'focal %':>8} {'pp px':>6}")
    for p in rep["cameras"]:
        e = ce[p["camera"]]
        print(f"{p['camera']:<8} {p['frames']:>6} {p['image_rms_px']:>9.4f} {e['centre_mm']:>10.3f} "
              f"{e['rotation_deg']:>8.4f} {e['focal_pct']:>8.4f} {e['principal_px']:>6.2f}")
    print(f"max: centre {max(v['centre_mm'] for v in ce.values()):.3f} mm (target 1), "
          f"rotation {max(v['rotation_deg'] for v in ce.values()):.4f} deg (0.02), "
          f"focal {max(v['focal_pct'] for v in ce.values()):.4f} % (0.1); "
          f"bundle RMS {rep['bundle']['rms_px']:.4f} px (0.1)")
    h = rep["wand"].get("held_out")
    if h and h["frames_measured"]:
        print(f"held-out wand frames {h['frames_measured']}/{h['frames']}: length error mean "
              f"{h['length_error_mean_mm']:+.4f} +- {h['length_error_sem_mm']:.4f} mm, RMS {h['length_error_rms_mm']:.4f} mm; "
              f"{h['frames_min_views']} frames seen by >= {h['min_views']} cameras: RMS "
              f"{h['length_error_rms_min_views_mm']:.4f} mm (one noisy frame per wand frame)")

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
    print(f"labelled-marker 3D error, Phase I and II ({len(Xe)} markers): estimated cameras {r_est:.4f} mm, "
          f"truth cameras {r_tru:.4f} mm, ratio {r_est / r_tru:.2f} (target 1.5; truth-camera reconstruction {dt:.0f} s)")
    print(f"  after the best rigid fit to truth: {r_rigid:.4f} mm; the rest is the world frame "
          f"(offset {np.round((Xe - Te).mean(0), 4).tolist()} mm, rotation {ang:.4f} deg)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
