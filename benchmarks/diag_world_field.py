"""Diagnostic (evaluation side: reads RUN/truth): where the estimated cameras' world-frame
error at the manipulator markers comes from, and how much a better L-frame measurement
would buy.

The estimated-camera labelled-marker error of a run is, to first order, the
truth-camera error plus the cameras' own error at each marker: e_cam(X) = the
marker's exact projections (truth lenses, truth visibility) triangulated with the
estimated cameras, minus the same through the truth cameras' OpenCV fit (which the
truth-camera reconstruction used).  So with the truth-camera reconstruction of a
run at hand (TRUTHREC: a clone of RUN reconstructed with `cameras_from="truth"`,
e.g. by benchmarks/bench_camera_calibration.py's clone, kept), the figure of any
other camera set costs one triangulation instead of a reconstruction:

    proxy = RMS |X_truthcam + e_cam(X) - X_true|,   ratio = proxy / RMS |X_truthcam - X_true|

On the default vandriel2009 run the proxy gives 0.0210 mm against the bench's
0.0203 mm (ratio 1.55 against 1.50), the rigid-fit residual 0.0145 in both.

Printed: the proxy of the run's cameras; e_cam's affine fit over the markers
(offset at their centroid, gradient in um/m: scale, strain and rotation; the RMS
left after it); and with --variants, the proxy after calibrating the run's own
wand wave again with other L-frame observations: ``pipeline`` (the stage's mean
centroids, the run's cameras again), ``exact`` (the truth markers' exact
projections), ``ideal`` (a perfect sphere's centroid, benchmarks/diag_lframe_bias.py)
``nobundle`` (the pipeline's observations, L-frame not in the bundle) and
``perfect`` (every wand observation the exact projection of the truth marker, no
noise, and the exact L-frame: what the calibration method alone gives).

Default vandriel2009 run (480 markers): run's cameras 1.55 (offset (0.0047, 0.0001,
0.0106) mm, rotation 0.0024 deg, affine residual 0.0019 mm); ideal 1.56; exact 1.52;
nobundle 1.78; perfect 1.51 (a pure rigid motion: rotation 0.0031 deg, offset
(0.001, 0.000, 0.0097) mm, affine residual 0.0004 mm).

Run: .venv/bin/python benchmarks/diag_world_field.py RUN TRUTHREC [--variants exact,ideal] [--cache FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.diag_lframe_bias import TruthCam, ideal_centroid  # noqa: E402
from prs_mocap.cameras.calibration.wand import WandCalConfig, calibrate_cameras, nominal_intrinsics  # noqa: E402
from prs_mocap.common.geometry import umeyama  # noqa: E402
from prs_mocap.cameras.model import load_cameras  # noqa: E402
from prs_mocap.reconstruction.triangulation import refine_points  # noqa: E402
from prs_mocap.rig.calibration_objects import lframe  # noqa: E402
from prs_mocap.rig.design import load_run_design  # noqa: E402


class Markers:
    """Labelled markers of the truth-camera reconstruction with their truth and visibility."""

    def __init__(self, run: Path, truthrec: Path, tcams: list[TruthCam]):
        P, V, X = [], [], []
        for f in sorted((truthrec / "reconstruction").glob("phase*.json")):
            rec = json.loads(f.read_text())["markers"]
            m = json.loads((run / "truth" / "markers" / f.name).read_text())["markers"]
            vis = json.loads((run / "truth" / "visibility" / f.name).read_text())["cameras"]
            for lab, r in rec.items():
                P.append(m[lab])
                X.append(r["xyz"])
                V.append([lab in vis.get(c.name, []) for c in tcams])
        self.truth, self.vis, self.xt = np.array(P), np.array(V), np.array(X)
        self.uv = np.stack([c.project(self.truth) for c in tcams])
        self.uv[~self.vis.T] = np.nan
        self.e_fit = self._through(load_cameras(run / "truth" / "cameras.json"))

    def _through(self, cams) -> np.ndarray:
        ideal = np.stack([c.undistort_points(self.uv[i]) for i, c in enumerate(cams)])
        ideal[~self.vis.T] = np.nan
        return refine_points(cams, ideal, iterations=8).X - self.truth

    def e_cam(self, cams) -> np.ndarray:
        return self._through(cams) - self.e_fit

    def proxy(self, name: str, cams) -> np.ndarray:
        e = self.e_cam(cams)
        E = self.xt + e - self.truth
        rt = np.sqrt((np.linalg.norm(self.xt - self.truth, axis=1) ** 2).mean())
        r = np.sqrt((np.linalg.norm(E, axis=1) ** 2).mean())
        _, R, t = umeyama(self.xt + e, self.truth, with_scale=False)
        rig = np.sqrt((np.linalg.norm((self.xt + e) @ R.T + t - self.truth, axis=1) ** 2).mean())
        ang = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))
        print(
            f"{name:<22} proxy {r:.4f} mm / truth cameras {rt:.4f} mm = ratio {r / rt:.2f}; after the rigid fit "
            f"{rig:.4f} mm; e_cam mean {np.round(e.mean(0), 4).tolist()} mm, rotation {ang:.4f} deg"
        )
        return e

    def affine(self, e: np.ndarray) -> None:
        X = self.truth
        A = np.hstack([np.ones((len(X), 1)), X - X.mean(0)])
        coef, *_ = np.linalg.lstsq(A, e, rcond=None)
        G = coef[1:].T  # G[i, j] = d e_i / d x_j
        r = e - A @ coef
        rot = 0.5 * np.array([G[2, 1] - G[1, 2], G[0, 2] - G[2, 0], G[1, 0] - G[0, 1]])
        print(
            f"  e_cam affine fit over {len(X)} markers (centroid {np.round(X.mean(0), 1).tolist()} mm): offset "
            f"{np.round(coef[0], 4).tolist()} mm; RMS {np.sqrt((e**2).sum(1).mean()):.4f} -> "
            f"{np.sqrt((r**2).sum(1).mean()):.4f} mm after it"
        )
        print(
            "  gradient d e_i / d x_j (um/m), rows x, y, z: "
            + "; ".join(" ".join(f"{v:+6.1f}" for v in row) for row in G * 1e6)
            + f"; rotation vector {np.round(rot * 1e6, 1).tolist()} urad"
        )


def wand_and_lframe_observations(run: Path, cache: Path | None) -> dict:
    """The stage's wand uv and L-frame mean centroids of RUN (as calibrate_run computes them)."""
    if cache is not None and cache.exists():
        return pickle.loads(cache.read_bytes())
    import prs_mocap.stages.calibrate_cameras as S

    got = {}
    orig = S.calibrate_cameras

    def spy(nominal, uv, length, lf_pts, world, cfg):
        got.update(uv=uv, lf=lf_pts)
        return orig(nominal, uv, length, lf_pts, world, cfg)

    S.calibrate_cameras = spy
    try:
        with tempfile.TemporaryDirectory(prefix="diag_world_") as tmp:
            clone = Path(tmp) / "run"
            clone.mkdir()
            os.symlink(run / "renders", clone / "renders")
            for n in ("design.toml", "plan.json"):
                shutil.copy(run / n, clone / n)
            S.calibrate_run(clone, log=lambda m: None)
    finally:
        S.calibrate_cameras = orig
    if cache is not None:
        cache.write_bytes(pickle.dumps(got))
    return got


def exact_wand(run: Path, tcams: list[TruthCam], uv: np.ndarray) -> np.ndarray:
    """The stage's wand observations (C, F, 2, 2) with each blob replaced by the exact
    projection of the truth wand marker nearest to it (same frames and views, no noise)."""
    uv = uv.copy()
    for f in range(uv.shape[1]):
        m = json.loads((run / "truth" / "markers" / f"wand.{f + 1}.json").read_text())["markers"]
        X = np.array([m["wand.1"], m["wand.2"]])
        for c in range(uv.shape[0]):
            if np.isfinite(uv[c, f]).all():
                p = tcams[c].project(X)
                uv[c, f] = p[np.argmin(np.linalg.norm(p[None] - uv[c, f][:, None], axis=2), axis=1)]
    return uv


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("truthrec", type=Path, help="RUN's clone reconstructed with the truth cameras")
    ap.add_argument(
        "--variants", default="", help="comma list of pipeline, exact, ideal, nobundle, perfect"
    )
    ap.add_argument(
        "--cache", type=Path, help="pickle of the wand/L-frame observations (made if missing)"
    )
    a = ap.parse_args(argv)
    run = a.run
    tcams = [TruthCam(d) for d in json.loads((run / "truth" / "cameras.json").read_text())]
    mk = Markers(run, a.truthrec, tcams)
    mk.affine(mk.proxy("run's cameras", load_cameras(run / "cameras" / "estimated.json")))
    variants = [v for v in a.variants.split(",") if v]
    if not variants:
        return 0
    scene = load_run_design(run).scene
    sc = scene.cameras
    obs = wand_and_lframe_observations(run, a.cache)
    LX = np.array(
        list(
            json.loads((run / "truth" / "markers" / "lframe.json").read_text())["markers"].values()
        )
    )
    radius = scene.lframe.marker_diameter_mm / 2
    nominal = [
        nominal_intrinsics(c.name, sc.width, sc.height, c.lens_mm, sc.sensor_width_mm)
        for c in sc.camera
    ]
    for v in variants:
        cfg = WandCalConfig.for_scene(scene)  # as the stage configures it
        lf, uv = obs["lf"], obs["uv"]
        if v == "perfect":
            lf, uv = [c.project(LX) for c in tcams], exact_wand(run, tcams, uv)
        elif v == "exact":
            lf = [c.project(LX) for c in tcams]
        elif v == "ideal":
            lf = [np.array([ideal_centroid(c, X, radius) for X in LX]) for c in tcams]
        elif v == "nobundle":
            cfg = WandCalConfig.for_scene(scene, lframe_in_bundle=False)
        elif v != "pipeline":
            raise SystemExit(f"unknown variant {v!r}")
        cams = calibrate_cameras(
            nominal, uv, scene.wand.length_mm, lf, lframe(scene).local, cfg
        ).cameras
        mk.affine(mk.proxy(v, cams))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
