"""Does the camera model follow the rendered lens?  Synthetic camera calibrations of
the default scene's cameras, perfect or noisy, for two lens shapes (issue 12).

The wand wave and the L-frame of the scene are projected through the cameras as
drawn (rig/drawn_cameras.py: the exact rendered projection, cameras/lens.py), with
optional Gaussian centroid noise, and calibrated from the nominal intrinsics
exactly as the stage does (prs_mocap.cameras.calibration.wand.calibrate_cameras).  The cameras'
own error at the markers, e_cam, is the exact projections of a grid over the
manipulator's volume (x, y in +-150 mm, z 0-300 mm) triangulated with the
estimated cameras, minus the grid; its best rigid fit gives the world frame's
rotation and shift.  The same for the truth file's OpenCV fit of each lens
(``truth-fit``) shows what the model alone costs.

Lenses:
- ``odd``: the scene's lens (cameras/lens.py odd_polynomial: theta = r/f + b r^3);
- ``even``: the lens of sessions 1-6, a quartic in r (k1..k4, even terms
  included) least-squares fitted to the Brown k1 lens of the same corner
  displacement.  OpenCV's radial model, odd in tan(theta), cannot follow its
  even terms (0.001-0.002 px RMS over the image, all cameras alike).

Measured (800 wand frames, 2026-12-20, seeds 4-6):

| lens, radial terms | inputs | e_cam RMS (mm) | rotation (deg) | z shift (mm) |
|---|---|---|---|---|
| even, k1 | perfect | 0.0155 | 0.0031 | +0.010 |
| even, k1, k2 | perfect | 0.0160 | 0.0032 | +0.011 |
| odd, k1, k2 | perfect | 0.0004 | 0.00005 | -0.0002 |
| even, k1 | wand 0.02 px, L-frame exact | 0.013-0.016 | 0.0030-0.0032 | +0.005-0.010 |
| odd, k1, k2 | wand 0.02 px, L-frame exact | 0.003-0.008 | 0.0002-0.0004 | -0.001-(-0.006) |

The even lens's rigid error (0.0031 deg, +0.010 mm) is what the rendered runs of
sessions 5-6 showed with perfect wand and L-frame observations (issue-world12.md:
0.0031 deg, 0.0097 mm): the model, not the images, made it.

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

import prs_mocap.rig.drawn_cameras as drawn_mod  # noqa: E402
from prs_mocap.cameras.calibration.wand import WandCalConfig, calibrate_cameras, nominal_intrinsics  # noqa: E402
from prs_mocap.common.geometry import umeyama  # noqa: E402
from prs_mocap.reports.evaluation import model_error  # noqa: E402
from prs_mocap.cameras.model import Camera, CameraGroup  # noqa: E402
from prs_mocap.rig.calibration_objects import lframe, wand_wave, world_from_base  # noqa: E402
from prs_mocap.rig.scene import load_scene  # noqa: E402


def even_polynomial(
    f_px: float, corner_px: float, r_corner_px: float, pixel_mm: float
) -> np.ndarray:
    """The lens of sessions 1-6: Blender k1..k4 (even terms too) least-squares fitted in
    theta to the Brown lens r_d = f t (1 + k1 t^2) of that corner displacement, over
    0 .. 1.25 corner radii."""
    u_c = r_corner_px / f_px
    k1 = corner_px / (f_px * u_c**3)
    rd = np.linspace(0.0, 1.25 * r_corner_px, 4001)
    u = rd / f_px
    for _ in range(50):
        u = u - (u * (1 + k1 * u * u) - rd / f_px) / (1 + 3 * k1 * u * u)
    r_mm = rd * pixel_mm
    A = np.stack([r_mm, r_mm**2, r_mm**3, r_mm**4], axis=1)
    a, *_ = np.linalg.lstsq(A, np.arctan(u), rcond=None)
    return np.concatenate([[0.0], -a]).astype(np.float32).astype(float)


def observe(drawn, wfb, truth: list[Camera], X: np.ndarray, noise_px: float, rng) -> np.ndarray:
    """uv (C, F, 2, 2) of the wand's two markers, both inside the image and apart, else NaN."""
    F = len(X)
    uv = np.full((len(drawn), F, 2, 2), np.nan)
    for c, d in enumerate(drawn):
        p = d.project(X.reshape(-1, 3), wfb).reshape(F, 2, 2) + rng.normal(0, noise_px, (F, 2, 2))
        ok = np.all(truth[c].in_image(p.reshape(-1, 2), 5).reshape(F, 2), 1) & (
            np.linalg.norm(p[:, 0] - p[:, 1], axis=1) > 12
        )
        uv[c, ok] = p[ok]
    return uv


def field_error(cams: list[Camera], drawn, wfb, grid: np.ndarray) -> dict:
    """e_cam over the grid: RMS (mm), best rigid fit's rotation (deg) and shift (mm)."""
    obs = [d.project(grid, wfb) for d in drawn]
    ideal = np.stack([c.undistort_points(o) for c, o in zip(cams, obs)])
    X = CameraGroup(cams).refine(ideal).X
    _, R, t = umeyama(grid, X, with_scale=False)
    return {
        "rms": float(np.sqrt(((X - grid) ** 2).sum(1).mean())),
        "rot": float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))),
        "shift": t,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="scenes/vandriel2009.toml")
    ap.add_argument("--lens", choices=("odd", "even"), default="odd")
    ap.add_argument("--radial-terms", type=int, default=2, choices=(1, 2))
    ap.add_argument("--noise-px", type=float, default=0.0, help="wand centroid noise (px)")
    ap.add_argument("--frames", type=int, default=800)
    ap.add_argument("--seeds", type=int, nargs="+", default=[4])
    ap.add_argument(
        "--lframe-exact", action="store_true", help="no noise on the L-frame's centroids"
    )
    a = ap.parse_args(argv)
    if a.lens == "even":
        drawn_mod.odd_polynomial = even_polynomial  # the drawn cameras' lens shape
    scene = load_scene(a.scene)
    wfb = world_from_base(scene)
    drawn = drawn_mod.drawn_cameras(scene)
    tds = [d.truth_dict(wfb) for d in drawn]
    truth = [Camera.from_dict(d) for d in tds]
    sc = scene.cameras
    nominal = [
        nominal_intrinsics(s.name, sc.width, sc.height, s.lens_mm, sc.sensor_width_mm)
        for s in sc.camera
    ]
    g = np.stack(
        np.meshgrid(np.linspace(-150, 150, 7), np.linspace(-150, 150, 7), np.linspace(0, 300, 5)),
        -1,
    ).reshape(-1, 3)
    W = lframe(scene).world
    cfg = WandCalConfig(held_out_every=0, radial_terms=a.radial_terms)
    tf = field_error(truth, drawn, wfb, g)
    print(
        f"lens {a.lens}, radial terms {a.radial_terms}, wand noise {a.noise_px} px, {a.frames} frames, "
        f"L-frame {'exact' if a.lframe_exact or a.noise_px == 0 else f'{cfg.lframe_sigma_px} px'}"
    )
    print(
        f"truth-fit cameras: e_cam RMS {tf['rms']:.5f} mm, rotation {tf['rot']:.5f} deg "
        f"(the OpenCV fit's own residual: {max(d['opencv_fit']['rms_px'] for d in tds):.5f} px RMS at worst)"
    )
    for seed in a.seeds:
        rng = np.random.default_rng(seed)
        uv = observe(drawn, wfb, truth, wand_wave(scene, a.frames).markers, a.noise_px, rng)
        s_lf = 0.0 if (a.lframe_exact or a.noise_px == 0) else cfg.lframe_sigma_px
        lf = [d.project(W, wfb) + rng.normal(0, s_lf, (len(W), 2)) for d in drawn]
        t0 = time.process_time()
        cal = calibrate_cameras(nominal, uv, scene.wand.length_mm, lf, W, cfg)
        fe = field_error(cal.cameras, drawn, wfb, g)
        me = [model_error(c, d, t)["model_error_px"] for c, d, t in zip(cal.cameras, tds, truth)]
        print(
            f"seed {seed}: e_cam RMS {fe['rms']:.5f} mm, rotation {fe['rot']:.5f} deg, "
            f"shift {np.round(fe['shift'], 4).tolist()} mm; model error max-camera RMS "
            f"{max(m['rms'] for m in me):.4f} px, max {max(m['max'] for m in me):.4f} px "
            f"({time.process_time() - t0:.0f} s CPU)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
