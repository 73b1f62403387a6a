"""`prs-mocap calibrate-cameras RUN`: wand wave + L-frame renders -> RUN/cameras/estimated.json.

Honest inputs only (never RUN/truth): RUN/design.toml for the nominal lens and
sensor (initial intrinsics), the known wand length and the known L-frame marker
coordinates; the renders RUN/renders/wand.<k>/<camera>.exr (one noisy sensor
frame per wand frame: the wand moves, a dynamic capture) and
RUN/renders/lframe/<camera>.exr (static: mean centroids over the [lframe]
frames).  Stray light is masked with the calibration session's own masks
(blobs static through the wave: reconstruction/masks.py says why), never with
the manipulator's masking capture, so the result does not depend on whether
`reconstruct` ran first.  Writes RUN/cameras/estimated.json (a camera file,
docs/user-guide.md; dist = [k1, k2, 0, 0, 0]), RUN/cameras/covariance.json (their
world-frame covariance, cameras/calibration/covariance.py) and RUN/cameras/report.json,
and prints the report table.

`prs-mocap render-calibration SCENE --out RUN` writes and renders the wand and
L-frame jobs (resumable: existing renders are skipped).
"""

from __future__ import annotations

import argparse
import re
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Callable

import numpy as np

from prs_mocap.cameras.calibration.covariance import bundle_camera_covariance
from prs_mocap.cameras.calibration.wand import (
    WandCalConfig,
    WandCalibration,
    calibrate_cameras,
    format_report,
    nominal_intrinsics,
    wand_uv,
)
from prs_mocap.common.errors import MissingFileError, UsageError
from prs_mocap.common.io import write_json
from prs_mocap.common.rundir import RunDir
from prs_mocap.reconstruction.blobs import BlobConfig, Blobs, detect_blobs, detect_blobs_many
from prs_mocap.cameras.model import Camera, save_cameras
from prs_mocap.reconstruction.capture import ReconConfig, link_blobs, sensor_and_blobs
from prs_mocap.reconstruction.exr import ExrError, read_render
from prs_mocap.reconstruction.masks import apply_masks, static_masks
from prs_mocap.reconstruction.sensor import SensorModel, frame_rng
from prs_mocap.rig.calibration_objects import LFRAME_CAPTURE, WAND_CAPTURE, lframe
from prs_mocap.rig.design import load_run_design

from prs_mocap.common.workers import map_in_workers

_WAND_RE = re.compile(rf"^{WAND_CAPTURE}\.(\d+)$")


def wand_captures(run: Path) -> list[str]:
    """The rendered wand frames wand.<k>, in k order."""
    d = RunDir(run).renders
    ks = (
        sorted(
            int(m.group(1))
            for p in d.iterdir()
            if p.is_dir() and (m := _WAND_RE.match(p.name)) and any(p.glob("*.exr"))
        )
        if d.is_dir()
        else []
    )
    return [f"{WAND_CAPTURE}.{k}" for k in ks]


def _wand_frame_blobs(
    run: Path, names: list[str], seed: int, sensor, bcfg, floor, cid: str
) -> tuple[list[Blobs | None], list[str]]:
    """Every blob of one wand frame in every camera (one noisy sensor frame each; None:
    no usable image) and the image problems (a missing or corrupt image drops that view)."""
    out: list[Blobs | None] = [None] * len(names)
    problems = []
    frames, pixels, at = [], [], []
    for c, cam in enumerate(names):
        try:
            img = read_render(run, cid, cam)
        except ExrError as e:
            problems.append(str(e))
            continue
        pix = sensor.simulated_pixels(img, floor)
        frames.append(
            next(
                sensor.iter_frames(
                    img, frame_rng(seed, cid, cam), n_frames=1, floor=floor, pixels=pix
                )
            )
        )
        pixels.append(pix)
        at.append(c)
    if len({f.shape for f in frames}) > 1:  # images of different sizes: one by one
        found = [detect_blobs(f, bcfg, candidates=p) for f, p in zip(frames, pixels)]
    else:  # the frame's cameras in one pass (the same blobs)
        found = detect_blobs_many(frames, bcfg, candidates=pixels)
    for c, b in zip(at, found):
        out[c] = b
    return out, problems


def _warn_views(problems: list[str], log, limit: int = 5) -> None:
    for msg in problems[:limit]:
        log(f"  warning: {msg}; view dropped")
    if len(problems) > limit:
        log(f"  warning: {len(problems) - limit} more unusable wand images; views dropped")


def _masked_valid(b: Blobs | None, cam: str, masks) -> Blobs | None:
    if b is None:
        return None
    b = apply_masks(b, cam, masks)
    return b.select(b.valid)


@dataclass
class _Session:
    """A run's calibration session: the run, its scene, the camera names, the sensor
    model, the blob detector and its frame floor, and where progress lines go."""

    run: Path
    scene: object
    names: list[str]
    sensor: SensorModel
    bcfg: BlobConfig
    floor: float | None
    log: Callable[[str], None]


def _wand_observations(ses: _Session, ids: list[str]) -> tuple[np.ndarray, dict]:
    """The wand's two blobs per (camera, frame) uv (C, F, 2, 2) px (NaN where a camera
    does not see exactly two), after the session's static masks; and those masks."""
    names = ses.names
    blobs: list[list[Blobs | None]] = [[None] * len(ids) for _ in names]
    task = partial(
        _wand_frame_blobs, ses.run, names, ses.scene.seed, ses.sensor, ses.bcfg, ses.floor
    )
    # frames are independent: over the cores once there are enough to pay for the workers
    problems: list[str] = []
    for f, (row, bad) in enumerate(map_in_workers(task, ids, min_items=50)):
        problems += bad
        for c, b in enumerate(row):
            blobs[c][f] = b
    _warn_views(problems, ses.log)
    # the calibration session's own masks (reconstruction/masks.py: what a mask means)
    masks = static_masks(dict(zip(names, blobs)))
    blobs = [[_masked_valid(b, cam, masks) for b in row] for cam, row in zip(names, blobs)]
    uv = wand_uv(blobs)
    ses.log(
        f"wand: {len(ids)} frames; frames with exactly two blobs per camera: "
        + ", ".join(f"{n} {int(np.isfinite(uv[c, :, 0, 0]).sum())}" for c, n in enumerate(names))
    )
    return uv, masks


def _lframe_view(ses: _Session, cam: str, masks: dict) -> np.ndarray:
    """Camera ``cam``'s L-frame blobs: mean centroids (n, 2) distorted px over the
    static capture's frames (linked as the reconstruction links a static capture)."""
    static = ReconConfig()
    try:
        img = read_render(ses.run, LFRAME_CAPTURE, cam)
    except ExrError as e:
        ses.log(f"  warning: {e}; L-frame view dropped")
        return np.zeros((0, 2))
    fb = []
    pix = ses.sensor.simulated_pixels(img, ses.floor)
    for frs in ses.sensor.frame_chunks(
        img,
        frame_rng(ses.scene.seed, LFRAME_CAPTURE, cam),
        n_frames=ses.scene.lframe.frames,
        floor=ses.floor,
        pixels=pix,
    ):
        for b in detect_blobs_many(frs, ses.bcfg, candidates=[pix] * len(frs)):
            b = apply_masks(b, cam, masks)
            fb.append(b.select(b.valid))
    xy, _, _ = link_blobs(fb, static.link_px, static.min_presence)
    with np.errstate(invalid="ignore"):
        return np.nanmean(xy, axis=0) if xy.shape[1] else np.zeros((0, 2))


def _save_calibration(run: Path, cal: WandCalibration, log) -> None:
    """RUN/cameras: the estimated cameras, their covariance (none without a bundle
    that holds it) and the report; the report's table to ``log``."""
    save_cameras(RunDir(run).estimated_cameras, cal.cameras)
    if cal.bundle is not None:
        bundle_camera_covariance(cal.bundle).save(RunDir(run).camera_covariance)
    else:
        RunDir(run).camera_covariance.unlink(missing_ok=True)
    report = cal.report.to_json()
    write_json(RunDir(run).camera_report, report)
    log(format_report(report))


@dataclass
class StageInputs:
    """What the calibration solves from: the starting cameras (nominal intrinsics, no
    pose), the wand's uv (C, F, 2, 2) distorted px, its length (mm), the L-frame's
    blobs per camera (n_c, 2) px and its markers (n, 3) mm in its own frame (None:
    no L-frame capture), the configuration, the wand capture names and the masks."""

    nominal: list[Camera]
    uv: np.ndarray
    length_mm: float
    lframe_pts: list[np.ndarray] | None
    lframe_local: np.ndarray | None
    cfg: WandCalConfig
    captures: list[str]
    masks: dict


def stage_inputs(
    run: Path, cfg: WandCalConfig | None = None, log=print, nominal: list[Camera] | None = None
) -> StageInputs:
    """The run's wand and L-frame observations (from its renders, through the sensor
    model and blob detection) and the starting cameras; see :func:`calibrate_run`."""
    run = Path(run)
    scene = load_run_design(run).scene
    sc = scene.cameras
    cfg = cfg or WandCalConfig.for_scene(scene)
    names = [c.name for c in sc.camera]
    if nominal is None:
        nominal = [
            nominal_intrinsics(c.name, sc.width, sc.height, c.lens_mm, sc.sensor_width_mm)
            for c in sc.camera
        ]
    sensor, bcfg = sensor_and_blobs(scene)
    ses = _Session(run, scene, names, sensor, bcfg, bcfg.frame_floor(), log)
    ids = wand_captures(run)
    if not ids:
        raise MissingFileError(
            f"{run}/renders: no wand captures (wand.<k>); run `prs-mocap render-calibration` first"
        )
    uv, masks = _wand_observations(ses, ids)
    lf_pts = None
    if RunDir(run).render_dir(LFRAME_CAPTURE).is_dir():
        lf_pts = [_lframe_view(ses, cam, masks) for cam in names]
    else:
        log("warning: no L-frame capture (renders/lframe): cameras stay in the root camera's frame")
    # the world frame is the L-frame's: its markers' known coordinates are in its own frame
    local = lframe(scene).local if lf_pts else None
    return StageInputs(nominal, uv, scene.wand.length_mm, lf_pts, local, cfg, ids, masks)


def calibrate_inputs(inp: StageInputs) -> WandCalibration:
    """The calibration of a run's observations (no file written)."""
    cal = calibrate_cameras(
        inp.nominal, inp.uv, inp.length_mm, inp.lframe_pts, inp.lframe_local, inp.cfg
    )
    cal.report.wand.captures = inp.captures
    cal.report.wand.static_masks = {cam: int(len(m.radii)) for cam, m in inp.masks.items()}
    return cal


def calibrate_run(
    run: Path, cfg: WandCalConfig | None = None, log=print, nominal: list[Camera] | None = None
) -> WandCalibration:
    """``nominal``: the starting intrinsics (default: the scene's nominal lens, image
    centre, no distortion; benchmarks start from worse ones)."""
    cal = calibrate_inputs(stage_inputs(run, cfg, log, nominal))
    _save_calibration(Path(run), cal, log)
    return cal


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate-cameras", help="wand + L-frame camera calibration of RUN")
    p.add_argument("run", type=Path)

    def _run(a: argparse.Namespace) -> int:
        calibrate_run(a.run)
        print(f"wrote {a.run / 'cameras' / 'estimated.json'} and report.json")
        return 0

    p.set_defaults(func=_run)

    r = sub.add_parser(
        "render-calibration", help="render the wand wave and the L-frame of SCENE into RUN"
    )
    r.add_argument("scene")
    r.add_argument("--out", required=True, type=Path, help="run directory")
    r.add_argument("--blender", help="render with this Blender binary instead of the bpy module")
    r.add_argument(
        "--samples",
        type=int,
        help="Cycles samples of both captures (default: [wand] samples, [lframe] samples)",
    )
    r.add_argument("--frames", type=int, help="wand frames (default: the scene's [wand] frames)")
    r.add_argument(
        "--truth-only", action="store_true", help="write jobs and RUN/truth, render nothing"
    )

    def _render(a: argparse.Namespace) -> int:
        from prs_mocap.lab.calibration_jobs import render_calibration

        if a.samples is not None and a.samples < 1:
            raise UsageError(f"--samples must be >= 1, got {a.samples}")
        wave = render_calibration(
            a.scene, a.out, a.blender, a.samples, a.frames, truth_only=a.truth_only
        )
        print(
            f"{'described' if a.truth_only else 'rendered'} {len(wave.poses)} wand frames "
            f"and the L-frame into {a.out}"
        )
        return 0

    r.set_defaults(func=_render)
