"""Camera calibration from a wand wave and an L-frame (cameras/calibration/wand.py).

Synthetic tests project the scene's wand wave and L-frame through "true" cameras
whose intrinsics differ from the nominal lens (focal ~1 %, principal point ~4 px,
radial distortion k1, k2 ~0.05), add centroid noise and shuffle the two wand
blobs, and run the full calibrate path starting from the NOMINAL intrinsics.
The rendered test goes through bpy, the sensor model and blob detection.
"""
from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from prs_mocap.lab.jobs import nominal_camera
from prs_mocap.cameras.model import Camera, load_cameras
from prs_mocap.cameras.calibration.wand import (CalibrationError, calibrate_cameras, nominal_intrinsics,
                                             wand_lengths)
from prs_mocap.rig.calibration_objects import lframe, wand_wave
from prs_mocap.rig.scene import load_scene

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "scenes" / "vandriel2009.toml"
NOISE_PX = 0.03          # per-frame centroid noise of the sensor model (the scene's [sensor])
HELD_OUT = 40


def _angle_deg(Ra, Rb):
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1))))


@pytest.fixture(scope="module")
def scene():
    return load_scene(SCENE)


def true_cameras(scene, seed=1):
    rng = np.random.default_rng(seed)
    out = []
    for spec in scene.cameras.camera:
        c = nominal_camera(spec, scene)
        K = c.K.copy()
        K[0, 0] *= 1 + rng.normal(0, 0.01)
        K[1, 1] = K[0, 0] * (1 + rng.normal(0, 0.001))
        K[0, 2] += rng.normal(0, 4)
        K[1, 2] += rng.normal(0, 4)
        out.append(Camera(c.name, c.width, c.height, K, [rng.normal(0, 0.05), rng.normal(0, 0.05), 0, 0, 0], c.R, c.t))
    return out


def nominal(scene):
    sc = scene.cameras
    return [nominal_intrinsics(s.name, sc.width, sc.height, s.lens_mm, sc.sensor_width_mm) for s in sc.camera]


def observe(cams, X, sigma, rng):
    """uv (C, F, 2, 2): exactly two blobs inside the image and apart (else dropped), random blob order."""
    F = len(X)
    uv = np.full((len(cams), F, 2, 2), np.nan)
    for c, cam in enumerate(cams):
        p = cam.project(X.reshape(-1, 3)).reshape(F, 2, 2) + rng.normal(0, sigma, (F, 2, 2))
        ok = np.all(cam.in_image(p.reshape(-1, 2), 5).reshape(F, 2), 1) & (np.linalg.norm(p[:, 0] - p[:, 1], axis=1) > 12)
        sw = rng.random(F) < 0.5
        p[sw] = p[sw][:, ::-1]
        uv[c, ok] = p[ok]
    return uv


def lframe_obs(cams, scene, sigma, rng):
    # static capture: the mean centroid over the 120 frames
    W = lframe(scene).world
    return [cam.project(W) + rng.normal(0, sigma / np.sqrt(scene.sensor.frames), (len(W), 2)) for cam in cams]


def errors(est, truth):
    dC = [float(np.linalg.norm(a.center - b.center)) for a, b in zip(est, truth)]
    dA = [_angle_deg(a.R, b.R) for a, b in zip(est, truth)]
    dF = [float(100 * abs(a.K[0, 0] / b.K[0, 0] - 1)) for a, b in zip(est, truth)]
    return np.array(dC), np.array(dA), np.array(dF)


def run_synthetic(scene, frames, sigma, seed=2, length=None, uv_edit=None, planar=None):
    truth = true_cameras(scene)
    rng = np.random.default_rng(seed)
    wave = wand_wave(scene, frames + HELD_OUT, planar_z_mm=planar)
    uv = observe(truth, wave.markers, sigma, rng)
    if uv_edit is not None:
        uv_edit(uv)
    cal = calibrate_cameras(nominal(scene), uv[:, :frames], length or scene.wand.length_mm,
                            lframe_obs(truth, scene, sigma, rng), lframe(scene).world)
    return cal, truth, uv[:, frames:]


@pytest.fixture(scope="module")
def noisy(scene):
    return run_synthetic(scene, 300, NOISE_PX)


def test_noise_free_is_exact(scene):
    """Without noise the chain recovers the true cameras: any error left is a bug, not statistics."""
    cal, truth, held = run_synthetic(scene, 100, 0.0)
    dC, dA, dF = errors(cal.cameras, truth)
    assert cal.report.bundle.rms_px < 1e-4
    assert dC.max() < 0.05 and dA.max() < 0.002 and dF.max() < 0.001, (dC, dA, dF)
    k = np.array([[c.dist[0], c.dist[1]] for c in cal.cameras]) - np.array([[c.dist[0], c.dist[1]] for c in truth])
    assert np.abs(k).max() < 1e-4
    lengths = wand_lengths(cal.cameras, held)
    assert np.nanmax(np.abs(lengths - scene.wand.length_mm)) < 1e-3


def test_noisy_calibration_accuracy(scene, noisy):
    """0.03 px centroid noise, 300 wand frames, intrinsics + k1, k2 free.

    Tolerances: the centre error is mostly along the viewing axis and is the
    focal-length error times the distance (0.05 % x 2.1 m = 1 mm); the
    orientation error is mostly the principal-point error over fx (0.5 px / 1212 px
    = 0.024 deg), a correlation the wand wave cannot break at this noise.  Both
    are statistical (test_noise_free_is_exact gives ~0).  What matters downstream,
    3D lengths, is checked on held-out frames to 0.05 mm."""
    cal, truth, held = noisy
    dC, dA, dF = errors(cal.cameras, truth)
    rep = cal.report.to_json()
    assert rep["bundle"]["rms_px"] < 0.05                   # ~ sqrt(2) x 0.03 px
    for p in rep["cameras"]:
        # the wave fills the images, so a camera sees ~60 % of the 270 bundle frames
        assert p["frames"] >= 140 and p["image_rms_px"] < 0.05 and p["world_rms_mm"] < 0.15
    assert dC.max() < 1.5, dC
    assert np.sqrt((dC ** 2).mean()) < 1.0, dC
    assert dA.max() < 0.04, dA
    assert dF.max() < 0.1, dF
    assert abs(rep["lframe"]["scale"] - 1) < 2e-4
    assert rep["lframe"]["rms_mm"] < 0.05
    lengths = wand_lengths(cal.cameras, held)
    dl = lengths[np.isfinite(lengths)] - scene.wand.length_mm
    assert dl.size >= HELD_OUT - 2
    assert abs(dl.mean()) < 0.03 and np.sqrt((dl ** 2).mean()) < 0.05, dl
    assert abs(rep["wand"]["length_error_mean_mm"]) < 0.01
    h = rep["wand"]["held_out"]                              # every 10th frame, left out of the bundle
    assert h["frames"] == 30 and h["frames_measured"] >= 28, h
    assert abs(h["length_error_mean_mm"]) < 0.03 and h["length_error_rms_mm"] < 0.05, h


def test_l_frame_sets_world_frame(scene, noisy):
    """The L-frame lies on the base plane: the calibrated cameras reproject it where the truth does."""
    cal, truth, _ = noisy
    W = lframe(scene).world
    for a, b in zip(cal.cameras, truth):
        assert np.abs(a.project(W) - b.project(W)).max() < 0.1


def test_planar_wave_is_detected(scene):
    with pytest.raises(CalibrationError, match="one plane"):
        run_synthetic(scene, 100, NOISE_PX, planar=250.0)


def test_blind_camera_is_named(scene):
    def blind(uv):
        uv[3] = np.nan
    with pytest.raises(CalibrationError, match="camera 'cam4' sees no wand frame"):
        run_synthetic(scene, 60, NOISE_PX, uv_edit=blind)


def test_wrong_wand_length_is_detected(scene):
    with pytest.raises(CalibrationError, match=r"wand length or L-frame inconsistent: scale off by \+4\.\d+ %"):
        run_synthetic(scene, 60, NOISE_PX, length=250.0)


def test_few_frames_warning(scene):
    kept = []

    def few(uv):
        seen = np.flatnonzero(np.isfinite(uv[1, :60, 0, 0]))
        uv[1, seen[15:]] = np.nan
        kept.extend(f for f in seen[:15] if f % 10 != 9)       # every 10th frame is held out
    cal, _, _ = run_synthetic(scene, 60, NOISE_PX, uv_edit=few)
    assert any(f"'cam2' sees only {len(kept)} wand frames" in w for w in cal.report.warnings), cal.report.warnings


# ------------------------------------------------------------------ rendered, through bpy

RENDER_FRAMES = 160
RENDER_SAMPLES = None      # the scene's: [wand] samples 8, [lframe] samples 256


STRAYS = 6                 # [lframe] stray_markers of the rendered test: loose markers near the L-frame


@pytest.fixture(scope="module")
def rendered_calibration(tmp_path_factory):
    """The real scene with STRAYS stray markers in the L-frame capture: wand wave
    (RENDER_FRAMES frames), L-frame and the manipulator's masking capture, through bpy."""
    from prs_mocap.lab.calibration_jobs import render_calibration
    from tests.helpers import prs_mocap

    base = tmp_path_factory.mktemp("calib")
    scene_path = base / "strays.toml"
    scene_path.write_text(SCENE.read_text() + f"\n[lframe]\nstray_markers = {STRAYS}\n")
    run = base / "run"
    t0 = time.time()
    render_calibration(str(scene_path), run, samples=RENDER_SAMPLES, frames=RENDER_FRAMES)
    render_s = time.time() - t0
    p = prs_mocap("render", str(scene_path), "--out", str(run), "--captures", "mask", check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    return run, render_s


def _analysis_copy(src: Path, dst: Path, with_truth_cameras: bool = False) -> Path:
    """The renders (linked), scene, design and plan of src; no truth unless the truth cameras are asked for."""
    dst.mkdir(parents=True)
    (dst / "renders").symlink_to((src / "renders").resolve())
    for name in ("scene.toml", "design.toml", "plan.json"):
        shutil.copy(src / name, dst / name)
    if with_truth_cameras:
        (dst / "truth").mkdir()
        shutil.copy(src / "truth" / "cameras.json", dst / "truth" / "cameras.json")
    return dst


@pytest.mark.render
def test_rendered_wand_calibration(rendered_calibration, tmp_path):
    """Render the real scene's wand wave (RENDER_FRAMES frames at its [wand] samples) and
    L-frame (with STRAYS stray markers), calibrate through `prs-mocap calibrate-cameras`
    with RUN/truth removed, and compare with the truth cameras (the drawn cameras of
    rig/drawn_cameras.py: lens distortion of 3-5 px at the corners, focal and principal
    point off nominal).

    Tolerances: measured here 0.72 mm centre, 0.044 deg, 0.028 % focal, ~0.06 px RMS
    with 160 frames (the default 800 give 0.46 mm, 0.013 deg, 0.024 %: the orientation
    error is the principal point's, which the number of frames holds).  The bounds are
    ~2x that; a broken chain (wrong labels, wrong gauge, wrong scale) gives cm, degrees
    and percent.  The mean 3D wand length (scale) must hold to 0.03 mm (~4 standard
    errors of ~130 frames of 0.08 mm single-frame scatter).
    """
    from prs_mocap.cli import main

    src, render_s = rendered_calibration
    truth = load_cameras(src / "truth" / "cameras.json")
    run = _analysis_copy(src, tmp_path / "run")          # the stage must not need RUN/truth
    assert main(["calibrate-cameras", str(run)]) == 0
    est = load_cameras(run / "cameras" / "estimated.json")
    assert [c.name for c in est] == [c.name for c in truth]
    dC, dA, dF = errors(est, truth)
    print(f"render {render_s:.0f} s; centre {dC.max():.3f} mm, angle {dA.max():.4f} deg, focal {dF.max():.4f} %")
    from prs_mocap.common.io import read_json
    rep = read_json(run / "cameras" / "report.json")
    assert rep["bundle"]["rms_px"] < 0.1
    assert dC.max() < 1.5, dC
    assert dA.max() < 0.1, dA
    assert dF.max() < 0.06, dF
    assert abs(rep["wand"]["length_error_mean_mm"]) < 0.03
    assert rep["wand"]["length_error_rms_mm"] < 0.15
    assert abs(rep["lframe"]["scale_error_percent"]) < 0.05
    assert rep["lframe"]["in_bundle"] and rep["lframe"]["rms_mm"] < 0.03
    # the strays reached the identification and did not fool it (rms_mm above: right markers)
    assert rep["lframe"]["points_reconstructed"] >= len(lframe(load_scene(run / "scene.toml")).labels) + STRAYS // 2


@pytest.mark.render
def test_rendered_lframe_strays_identified(rendered_calibration):
    """Triangulate the rendered L-frame capture (STRAYS stray markers) with the truth
    cameras: the strays are reconstructed as points, and identification picks the
    five L-frame markers, each within 0.5 mm of its truth (mean centroids of 0.01 px
    give ~0.02 mm; a wrong assignment is >= 100 mm off)."""
    from prs_mocap.stages.reconstruct import sensor_and_blobs
    from prs_mocap.reconstruction.blobs import detect_blobs
    from prs_mocap.reconstruction.capture import link_blobs
    from prs_mocap.reconstruction.exr import read_render
    from prs_mocap.cameras.calibration.lframe import identify_markers, triangulate_lframe
    from prs_mocap.reconstruction.sensor import frame_rng

    run, _ = rendered_calibration
    scene = load_scene(run / "scene.toml")
    truth = load_cameras(run / "truth" / "cameras.json")
    sensor, bcfg = sensor_and_blobs(scene)
    pts = []
    for cam in truth:
        img = read_render(run, "lframe", cam.name)
        fb = [b.select(b.valid) for b in (detect_blobs(f, bcfg) for f in
                                         sensor.iter_frames(img, frame_rng(scene.seed, "lframe", cam.name), n_frames=10))]
        xy, _, _ = link_blobs(fb, 1.0, 0.5)
        pts.append(np.nanmean(xy, axis=0))
    X, n_views = triangulate_lframe(truth, pts)
    known = lframe(scene).world
    strays = np.array(json_load(run / "truth" / "markers" / "lframe.json")["strays"])
    assert len(strays) == STRAYS
    d_stray = np.linalg.norm(X[:, None] - strays[None], axis=-1).min(0)
    assert int((d_stray < 1.0).sum()) >= STRAYS // 2, d_stray      # strays really are in the capture
    idx, mismatch = identify_markers(X, known)
    err = np.linalg.norm(X[idx] - known, axis=1)
    print(f"L-frame with strays: {len(X)} points, {int((d_stray < 1).sum())} strays reconstructed; "
          f"marker errors {np.round(err, 3)} mm, mismatch {mismatch:.2e}")
    assert err.max() < 0.5, err


def json_load(path: Path):
    import json
    return json.loads(Path(path).read_text())


@pytest.mark.render
def test_camera_calibration_does_not_depend_on_stage_order(rendered_calibration, tmp_path):
    """calibrate-cameras alone, and reconstruct (which makes the manipulator's masks,
    RUN/reconstruction/masks.json) then calibrate-cameras: identical estimated.json
    and report.json.  The calibration session masks its own static blobs."""
    from tests.helpers import prs_mocap

    src, _ = rendered_calibration
    a = _analysis_copy(src, tmp_path / "a")
    p = prs_mocap("calibrate-cameras", str(a), check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    b = _analysis_copy(src, tmp_path / "b", with_truth_cameras=True)
    p = prs_mocap("reconstruct", str(b), "--cameras", "truth", check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    # the manipulator's masks exist (since the drawn cameras and the render probe the
    # default scene's masking capture has no stray blob, so case c plants some)
    assert (b / "reconstruction" / "masks.json").exists()
    p = prs_mocap("calibrate-cameras", str(b), check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    # a manipulator mask with many glints, some where wand blobs are (the default
    # scene's has 2 discs, which a 160-frame wave happens to miss): still no effect
    c = _analysis_copy(src, tmp_path / "c")
    from prs_mocap.reconstruction.masks import CameraMask, save_masks
    truth = {cam.name: cam for cam in load_cameras(src / "truth" / "cameras.json")}
    wand = np.array([list(json_load(src / "truth" / "markers" / f"wand.{k}.json")["markers"].values())
                     for k in range(1, 21)]).reshape(-1, 3)
    save_masks(c / "reconstruction" / "masks.json",
               {n: CameraMask(cam.project(wand), np.full(len(wand), 5.0)) for n, cam in truth.items()})
    p = prs_mocap("calibrate-cameras", str(c), check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    for name in ("estimated.json", "report.json"):
        assert (a / "cameras" / name).read_bytes() == (b / "cameras" / name).read_bytes(), name
        assert (a / "cameras" / name).read_bytes() == (c / "cameras" / name).read_bytes(), name
    rep = json_load(a / "cameras" / "report.json")
    print("static masks per camera:", rep["wand"]["static_masks"])


@pytest.mark.render
def test_damaged_calibration_images_drop_views_with_warnings(rendered_calibration, tmp_path):
    """A truncated wand image, a wand frame folder with one camera missing and an
    L-frame capture with one camera missing: calibrate-cameras warns, naming each
    file, drops those views and still calibrates (the cameras within the rendered
    test's bounds)."""
    from prs_mocap.common.io import read_json
    from tests.helpers import prs_mocap

    src, _ = rendered_calibration
    run = tmp_path / "run"
    (run / "renders").mkdir(parents=True)
    for name in ("scene.toml", "design.toml", "plan.json"):
        shutil.copy(src / name, run / name)
    damaged = {"wand.3": "cam2", "wand.4": "cam6", "lframe": "cam5"}
    for cap in sorted(p.name for p in (src / "renders").iterdir()):
        if cap not in damaged:
            (run / "renders" / cap).symlink_to((src / "renders" / cap).resolve())
            continue
        (run / "renders" / cap).mkdir()
        for exr in (src / "renders" / cap).glob("*.exr"):
            if exr.stem != damaged[cap]:
                (run / "renders" / cap / exr.name).symlink_to(exr.resolve())
    bad = run / "renders" / "wand.3" / "cam2.exr"
    bad.write_bytes((src / "renders" / "wand.3" / "cam2.exr").read_bytes()[:1000])
    p = prs_mocap("calibrate-cameras", str(run), check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    warn = [ln for ln in p.stdout.splitlines() if ln.strip().startswith("warning:")]
    assert len(warn) == 3, p.stdout[-3000:]
    assert any(str(bad) in w and "cannot read EXR" in w for w in warn), warn
    assert any(str(run / "renders" / "wand.4" / "cam6.exr") in w and "not found" in w for w in warn), warn
    assert any(str(run / "renders" / "lframe" / "cam5.exr") in w and "L-frame view dropped" in w for w in warn), warn
    est, truth = load_cameras(run / "cameras" / "estimated.json"), load_cameras(src / "truth" / "cameras.json")
    dC, dA, dF = errors(est, truth)
    assert dC.max() < 1.5 and dA.max() < 0.1 and dF.max() < 0.06, (dC, dA, dF)
    assert read_json(run / "cameras" / "report.json")["lframe"]["rms_mm"] < 0.03
