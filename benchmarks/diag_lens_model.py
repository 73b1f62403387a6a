"""Does the camera model follow the rendered lens?  Synthetic camera calibrations of
the default scene's cameras, perfect or noisy, for two lens shapes (issue 12).

The wand wave and the L-frame of the scene are projected through the cameras as
drawn (rig/drawn_cameras.py: the exact rendered projection, rig/lens.py), with
optional Gaussian centroid noise, and calibrated from the nominal intrinsics
exactly as the stage does (cameracal.wand.calibrate_cameras).  The cameras'
own error at the markers, e_cam, is the exact projections of a grid over the
manipulator's volume (x, y in +-150 mm, z 0-300 mm) triangulated with the
estimated cameras, minus the grid; its best rigid fit gives the world frame's
rotation and shift.  The same for the truth file's OpenCV fit of each lens
(``truth-fit``) shows what the model alone costs.

Lenses:
- ``even``: the scenes' lens (rig/lens.py fit_polynomial): a quartic in r (k1..k4,
  even terms included) least-squares fitted to a Brown k1 lens.  OpenCV's radial
  model, odd in tan(theta), cannot follow its even terms (0.001-0.002 px RMS over
  the image, all cameras alike);
- ``odd``: a counterfactual (``odd_polynomial`` here): theta = r/f + b r^3, the
  focal length exact on the axis and the same corner displacement.  A lens
  symmetric about its axis maps -theta to -r, so a real lens is odd; OpenCV's
  k1, k2 follow this one to ~0.001 px (k1 alone: 0.15-0.35 px at the corners).

Measured (800 wand frames, 2026-12-20; the noisy rows over seeds 4-6):

| lens, radial terms | inputs | e_cam RMS (mm) | rotation (deg) | z shift (mm) |
|---|---|---|---|---|
| even, k1 | perfect | 0.0161 | 0.0031 | +0.011 |
| even, k1, k2 | perfect | 0.0160 | 0.0032 | +0.011 |
| odd, k1, k2 | perfect | 0.0007 | 0.0001 | -0.0004 |
| even, k1 | wand 0.02 px, L-frame exact | 0.013-0.016 | 0.0030-0.0032 | +0.005-0.010 |
| odd, k1, k2 | wand 0.02 px, L-frame exact | 0.003-0.008 | 0.0002-0.0004 | -0.001-(-0.006) |

The even lens's rigid error (0.0031 deg, +0.010 mm) is what the rendered runs of
sessions 5-6 showed with perfect wand and L-frame observations (issue-world12.md:
0.0031 deg, 0.0097 mm): the model, not the images, made it.

Tried through the images (a branch, not adopted): the default scene rendered with
the odd lens and calibrated with k1, k2 gave the same marker figure as the even
lens (bench_camera_calibration: 0.0191 mm against 0.0128 with the truth cameras,
ratio 1.49, against 1.50; world-frame rotation 0.0032 deg), model error 0.0165 px
RMS, 0.074 px max.  So in the rendered chain the world frame's rotation has another
cause as large (the L-frame's 40 mean centroids: with their 0.008 px noise the
synthetic runs above rotate by 0.001-0.005 deg), and k2 costs precision where the
wave is short (as_built_mini's 100 frames: model error up to 0.21 px max, and a
rail marker seen by two cameras 5 mm off).

    .venv/bin/python benchmarks/diag_lens_model.py [--lens odd|even] [--radial-terms 2]
        [--noise-px 0] [--frames 800] [--seeds 4 5 6] [--lframe-exact] [--scene S]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import rig.drawn_cameras as drawn_mod  # noqa: E402
from cameracal.wand import WandCalConfig, calibrate_cameras, nominal_intrinsics  # noqa: E402
from common.geometry import umeyama  # noqa: E402
from pipeline.evaluate import model_error  # noqa: E402
from reconstruction.camera import Camera, CameraGroup  # noqa: E402
from rig.calibration_objects import lframe, wand_wave, world_from_base  # noqa: E402
from rig.scene import load_scene  # noqa: E402


def odd_polynomial(f_px: float, k1: float, pixel_mm: float, r_max_px: float) -> np.ndarray:
    """The counterfactual odd lens, in rig/lens.py fit_polynomial's signature: Blender
    k1, k3 (float32) of theta = r/f + b r^3 whose radial displacement at the corner
    radius (r_max_px / FIT_RADIUS_FACTOR, as rig/drawn_cameras.py calls it) is the Brown k1 lens's
    first-order one, k1 f u^3."""
    r_c = r_max_px / drawn_mod.FIT_RADIUS_FACTOR
    u = r_c / f_px
    corner_px = k1 * f_px * u ** 3
    f_mm, r_mm = f_px * pixel_mm, r_c * pixel_mm
    b = (np.arctan((r_c - corner_px) / f_px) - r_mm / f_mm) / r_mm ** 3
    return np.array([0.0, -1.0 / f_mm, 0.0, -b, 0.0]).astype(np.float32).astype(float)


def observe(drawn, wfb, truth: list[Camera], X: np.ndarray, noise_px: float, rng) -> np.ndarray:
    """uv (C, F, 2, 2) of the wand's two markers, both inside the image and apart, else NaN."""
    F = len(X)
    uv = np.full((len(drawn), F, 2, 2), np.nan)
    for c, d in enumerate(drawn):
        p = d.project(X.reshape(-1, 3), wfb).reshape(F, 2, 2) + rng.normal(0, noise_px, (F, 2, 2))
        ok = np.all(truth[c].in_image(p.reshape(-1, 2), 5).reshape(F, 2), 1) & \
            (np.linalg.norm(p[:, 0] - p[:, 1], axis=1) > 12)
        uv[c, ok] = p[ok]
    return uv


def field_error(cams: list[Camera], drawn, wfb, grid: np.ndarray) -> dict:
    """e_cam over the grid: RMS (mm), best rigid fit's rotation (deg) and shift (mm)."""
    obs = [d.project(grid, wfb) for d in drawn]
    ideal = np.stack([c.undistort_points(o) for c, o in zip(cams, obs)])
    X = CameraGroup(cams).refine(ideal).X
    _, R, t = umeyama(grid, X, with_scale=False)
    return {"rms": float(np.sqrt(((X - grid) ** 2).sum(1).mean())),
            "rot": float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))), "shift": t}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="scenes/vandriel2009.toml")
    ap.add_argument("--lens", choices=("even", "odd"), default="even")
    ap.add_argument("--radial-terms", type=int, default=1, choices=(1, 2))
    ap.add_argument("--noise-px", type=float, default=0.0, help="wand centroid noise (px)")
    ap.add_argument("--frames", type=int, default=800)
    ap.add_argument("--seeds", type=int, nargs="+", default=[4])
    ap.add_argument("--lframe-exact", action="store_true", help="no noise on the L-frame's centroids")
    a = ap.parse_args(argv)
    if a.lens == "odd":
        drawn_mod.fit_polynomial = odd_polynomial           # the drawn cameras' lens shape
    scene = load_scene(a.scene)
    wfb = world_from_base(scene)
    drawn = drawn_mod.drawn_cameras(scene)
    tds = [d.truth_dict(wfb) for d in drawn]
    truth = [Camera.from_dict(d) for d in tds]
    sc = scene.cameras
    nominal = [nominal_intrinsics(s.name, sc.width, sc.height, s.lens_mm, sc.sensor_width_mm) for s in sc.camera]
    g = np.stack(np.meshgrid(np.linspace(-150, 150, 7), np.linspace(-150, 150, 7), np.linspace(0, 300, 5)),
                 -1).reshape(-1, 3)
    W = lframe(scene).world
    cfg = WandCalConfig(held_out_every=0, radial_terms=a.radial_terms)
    tf = field_error(truth, drawn, wfb, g)
    print(f"lens {a.lens}, radial terms {a.radial_terms}, wand noise {a.noise_px} px, {a.frames} frames, "
          f"L-frame {'exact' if a.lframe_exact or a.noise_px == 0 else f'{cfg.lframe_sigma_px} px'}")
    print(f"truth-fit cameras: e_cam RMS {tf['rms']:.5f} mm, rotation {tf['rot']:.5f} deg "
          f"(the OpenCV fit's own residual: {max(d['opencv_fit']['rms_px'] for d in tds):.5f} px RMS at worst)")
    for seed in a.seeds:
        rng = np.random.default_rng(seed)
        uv = observe(drawn, wfb, truth, wand_wave(scene, a.frames).markers, a.noise_px, rng)
        s_lf = 0.0 if (a.lframe_exact or a.noise_px == 0) else cfg.lframe_sigma_px
        lf = [d.project(W, wfb) + rng.normal(0, s_lf, (len(W), 2)) for d in drawn]
        t0 = time.process_time()
        cal = calibrate_cameras(nominal, uv, scene.wand.length_mm, lf, W, cfg)
        fe = field_error(cal.cameras, drawn, wfb, g)
        me = [model_error(c, d, t)["model_error_px"] for c, d, t in zip(cal.cameras, tds, truth)]
        print(f"seed {seed}: e_cam RMS {fe['rms']:.5f} mm, rotation {fe['rot']:.5f} deg, "
              f"shift {np.round(fe['shift'], 4).tolist()} mm; model error max-camera RMS "
              f"{max(m['rms'] for m in me):.4f} px, max {max(m['max'] for m in me):.4f} px "
              f"({time.process_time() - t0:.0f} s CPU)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
