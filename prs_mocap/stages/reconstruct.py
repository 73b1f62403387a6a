"""`prs-mocap reconstruct RUN`: renders -> labelled 3D markers per capture.

Honest inputs only: the renders, the cameras (estimated by default; truth only
behind ``--cameras truth``), the design (RUN/design.toml) and the commanded q of
each capture (RUN/plan.json).  Labelling uses the design marker templates, with the design
model's marker positions at the commanded q as weak priors (what an operator
knows of where each body should be).  Writes RUN/reconstruction/<capture>.json
atomically; captures already reconstructed with the same cameras are skipped.
"""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path

import numpy as np

from prs_mocap.common.errors import MissingFileError, UsageError
from prs_mocap.common.io import read_json, write_json
from prs_mocap.common.rundir import RunDir
from prs_mocap.reconstruction.blobs import BlobConfig, detect_blobs
from prs_mocap.cameras.model import load_cameras
from prs_mocap.reconstruction.capture import (
    CaptureResult,
    ReconConfig,
    reconstruct_capture,
    sensor_and_blobs,
)
from prs_mocap.reconstruction.exr import ExrError, read_render
from prs_mocap.reconstruction.labelling import LabelConfig
from prs_mocap.reconstruction.masks import build_masks, load_masks, save_masks
from prs_mocap.reconstruction.occlusion import Solid, body_solids
from prs_mocap.reconstruction.sensor import SensorModel, frame_rng
from prs_mocap.reconstruction.trials import labelled_frames, save_npz
from prs_mocap.rig.bodies import body_transforms, shapes
from prs_mocap.rig.design import MASK_CAPTURE, load_run_design
from prs_mocap.rig.kinematics import forward

from prs_mocap.common.workers import map_in_workers


def camera_file(run: Path, which: str) -> Path:
    if which == "truth":
        return RunDir(run).truth_cameras
    if which == "estimated":
        return RunDir(run).estimated_cameras
    raise UsageError(f"--cameras must be 'estimated' or 'truth', got '{which}'")


def frames_file(run: Path, capture: str) -> Path:
    """RUN/reconstruction/frames/<capture>.npz: labelled per-frame points
    (prs_mocap.reconstruction.trials)."""
    return RunDir(run).frames(capture)


def make_masks(run: Path, cameras, sensor: SensorModel, blob_cfg: BlobConfig, seed: int) -> dict:
    """Per-camera masks of stray blobs from the masking capture (no markers in the volume)."""
    path = RunDir(run).masks
    if path.exists():
        return load_masks(path)
    if not RunDir(run).render_dir(MASK_CAPTURE).is_dir():
        return {}
    per_cam = {}
    for cam in cameras:
        try:
            img = read_render(run, MASK_CAPTURE, cam.name)
        except ExrError:
            continue
        rng = frame_rng(seed, MASK_CAPTURE, cam.name)
        # a few frames suffice: strays are static and bright
        per_cam[cam.name] = [
            detect_blobs(f, blob_cfg) for f in sensor.iter_frames(img, rng, n_frames=10)
        ]
    masks = build_masks(per_cam)
    save_masks(path, masks)
    return masks


_CTX: dict = {}  # state of the capture tasks in this process


def design_solids(design, T: dict[str, np.ndarray]) -> list[Solid]:
    """The design's bodies (boxes, cylinders) at body transforms T, world mm."""
    return body_solids(shapes(design.scene, design.geometry), T)


def _context(run: Path, cam_path: Path) -> dict:
    design = load_run_design(run)
    sensor, blob_cfg = sensor_and_blobs(design.scene)
    recon_cfg = ReconConfig(label=LabelConfig.for_placement(design.scene.markers.placement_mm))
    return dict(
        run=run,
        design=design,
        cams=load_cameras(cam_path),
        sensor=sensor,
        blob_cfg=blob_cfg,
        templates=design.templates(),
        recon_cfg=recon_cfg,
    )


def _init_worker(run: Path, cam_path: Path, masks: dict) -> None:
    _CTX.update(_context(run, cam_path), masks=masks)


def _reconstruct_one(cid: str) -> tuple[str, str | None, list[str]]:
    """Reconstruct capture cid into RUN/reconstruction/<cid>.json (atomic).
    Returns (cid, summary or None if it has no renders, image problems)."""
    x = _CTX
    run, design, cams = x["run"], x["design"], x["cams"]
    cap = design.capture(cid)
    images, problems = {}, []
    for cam in cams:
        try:
            images[cam.name] = read_render(run, cap.id, cam.name)
        except ExrError as e:
            problems.append(str(e))
    if not images:
        return cid, None, []
    # design-model priors at the commanded q: where each marker should roughly be
    g = design.geometry
    T = body_transforms(g, cap.q, forward(g, cap.q, check=False))
    priors = dict(zip(design.markers.labels, design.markers.world(T)))
    res: CaptureResult = reconstruct_capture(
        images,
        cams,
        x["sensor"],
        x["blob_cfg"],
        x["masks"],
        x["templates"],
        priors,
        seed=design.scene.seed,
        capture=cap.id,
        cfg=x["recon_cfg"],
        solids=design_solids(design, T),
        marker_radius_mm=design.scene.markers.diameter_mm / 2,
    )
    # the labelled per-frame points, for the per-trial C3D export (results/trials)
    save_npz(frames_file(run, cap.id), labelled_frames(res, x["sensor"].rate_hz))
    res.save(RunDir(run).reconstructed(cap.id))
    return (
        cid,
        (
            f"{len(res.markers)} labelled, {len(res.unlabelled)} unlabelled"
            + (f", {len(res.warnings)} warnings" if res.warnings else "")
        ),
        problems,
    )


def reconstruct_run(
    run: Path, cameras_from: str = "estimated", captures: list[str] | None = None, log=print
) -> list[str]:
    """Reconstruct every rendered manipulator capture of RUN; returns the ids written.

    Captures are independent and are spread over the cores (spawned workers);
    the results do not depend on how (each capture's sensor noise is seeded by
    its id)."""
    cam_path = camera_file(run, cameras_from)
    if not cam_path.is_file():
        raise MissingFileError(
            f"{cam_path}: camera file not found (run `prs-mocap calibrate-cameras {run}` first, "
            f"or give --cameras truth)"
        )
    ctx = _context(run, cam_path)
    design = ctx["design"]
    masks = make_masks(run, ctx["cams"], ctx["sensor"], ctx["blob_cfg"], design.scene.seed)
    out_dir = RunDir(run).reconstruction
    stamp = {
        "cameras": cameras_from,
        "camera_file_sha256": hashlib.sha256(cam_path.read_bytes()).hexdigest(),
    }
    stamp_path = RunDir(run).cameras_used
    if stamp_path.exists() and read_json(stamp_path) != stamp:
        for old in [
            *out_dir.glob("*.*.json"),
            *out_dir.glob("frames/*.npz"),
        ]:  # other cameras: redo all
            old.unlink()
    write_json(stamp_path, stamp)
    todo = [c.id for c in design.captures if (captures is None or c.id in captures)]
    todo = [cid for cid in todo if not RunDir(run).reconstructed(cid).exists()]
    _CTX.update(ctx, masks=masks)  # serial case; spawned workers build their own
    written, unrendered = [], []
    results = map_in_workers(
        _reconstruct_one, todo, initializer=_init_worker, initargs=(run, cam_path, masks)
    )
    for k, (cid, summary, problems) in enumerate(results, start=1):
        for msg in problems:  # a bad image loses that view only
            log(f"  warning: {msg}")
        if summary is None:
            unrendered.append(cid)
            continue
        written.append(cid)
        log(f"  [{k}/{len(todo)}] {cid}: {summary}")
    if unrendered:
        log(f"  {len(unrendered)} captures have no renders yet: {', '.join(unrendered)}")
    return written


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reconstruct", help="labelled 3D markers of every capture of RUN")
    p.add_argument("run", type=Path)
    p.add_argument("--cameras", default="estimated", choices=["estimated", "truth"])
    p.add_argument("--captures", help="comma-separated capture ids (default: all rendered)")

    def _run(a: argparse.Namespace) -> int:
        ids = a.captures.split(",") if a.captures else None
        done = reconstruct_run(a.run, a.cameras, ids)
        print(f"reconstructed {len(done)} captures into {a.run / 'reconstruction'}")
        return 0

    p.set_defaults(func=_run)
