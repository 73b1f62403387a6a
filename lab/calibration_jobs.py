"""Render jobs and truth for the camera-calibration captures (wand wave, L-frame).

Two jobs in the schema of blender/job.py, each with only its calibration object
(no manipulator): ``wand`` (a thin rod with two markers; captures ``wand.<k>``,
k = 1..N, one capture per wand position: a wand
wave is a dynamic capture, one rendered image per frame and camera) and
``lframe`` (box arms and their markers, one static capture ``lframe``).
Cameras as drawn (rig/drawn_cameras.py), exactly as lab/jobs.py gives them.  Truth
(RUN/truth/markers/<capture>.json, RUN/truth/poses.json, RUN/truth/cameras.json)
comes from rig/ in float64 and is for tests and evaluation only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from prs_mocap.common.errors import UsageError
from prs_mocap.common.io import read_json, write_json
from prs_mocap.common.rundir import RunDir
from prs_mocap.rig.calibration_objects import (
    LFRAME_BODY,
    LFRAME_CAPTURE,
    WAND_BODY,
    WAND_STEM_MM,
    WandWave,
    lframe,
    lframe_shapes,
    lframe_stem_mm,
    lframe_strays,
    wand_shapes,
    wand_wave,
    world_from_base,
)
from prs_mocap.rig.drawn_cameras import drawn_by_name
from prs_mocap.rig.scene import Scene

from prs_mocap.lab.jobs import dark_radiance
from prs_mocap.lab.render import run_jobs, write_parts
from prs_mocap.lab.truth_export import write_cameras

STRAY_BODY = "stray"  # [lframe] stray_markers: reflections the analysis does not know of
# first frame numbers (blend-file keyframes) of the calibration captures
WAND_FRAME0 = 10000
LFRAME_FRAME = 9000


def _cameras(scene: Scene, names: list[str]) -> list[dict]:
    drawn = drawn_by_name(scene)
    for n in names:
        if n not in drawn:
            raise UsageError(f"unknown camera '{n}' (scene {scene.path} has: {', '.join(drawn)})")
    return [drawn[n].job_entry(scene.render.strobe_radius_mm) for n in names]


def _base(scene: Scene, run: Path, samples: int, names: list[str]) -> dict:
    return {
        "version": 1,
        "run_dir": str(Path(run).resolve()),
        "samples": int(samples),
        "part_samples": min(int(samples), scene.render.part_samples),
        "seed": scene.seed,
        "dark_radiance": dark_radiance(scene),
        # a wand frame is two small markers on a black field (its IR-dark rod gets no
        # region where it stays dark): one more Cycles call costs ~3 ms, ~25000 of its
        # pixel-samples, not the manipulator scene's 80000 (blender/ir_cameras.py); the
        # wand and L-frame render then takes 0.81x the wall time, same sensor frames
        "region_overhead_pixel_samples": 25000,
        "resolution": [scene.cameras.width, scene.cameras.height],
        "blend_file": None,
        "write_truth": False,
        "markers_only": False,
        # RUN/truth/visibility (ray casts per capture and camera, ~5 % of a wand frame's
        # render) is for the manipulator's captures; nothing reads it for the wand or L-frame
        "write_visibility": False,
        "glints": False,  # matte calibration objects: no stray specular blobs
        "cameras": _cameras(scene, names),
    }


def wand_job(
    scene: Scene, run: Path, wave: WandWave, samples: int, camera_names: list[str] | None = None
) -> dict:
    names = camera_names or [c.name for c in scene.cameras.camera]
    job = _base(scene, run, samples, names)
    job["marker"] = {
        "diameter_mm": scene.wand.marker_diameter_mm,
        "stem_length_mm": WAND_STEM_MM,
        "stem_diameter_mm": min(3.0, scene.wand.rod_diameter_mm),
    }
    job["bodies"] = [{"name": WAND_BODY, "parent": None, "shapes": wand_shapes(scene)}]
    job["markers"] = [
        {
            "label": f"wand.{j + 1}",
            "body": WAND_BODY,
            "position_mm": p.tolist(),
            "normal": [1.0, 0.0, 0.0],
        }
        for j, p in enumerate(wave.local)
    ]  # stems up from the rod
    job["captures"] = [
        {
            "id": cid,
            "frame": WAND_FRAME0 + k,
            "cameras": list(names),
            "bodies": {WAND_BODY: T.tolist()},
        }
        for k, (cid, T) in enumerate(zip(wave.ids, wave.poses))
    ]
    return job


def lframe_job(
    scene: Scene, run: Path, samples: int, camera_names: list[str] | None = None
) -> dict:
    names = camera_names or [c.name for c in scene.cameras.camera]
    lf = lframe(scene)
    job = _base(scene, run, samples, names)
    job["marker"] = {
        "diameter_mm": scene.lframe.marker_diameter_mm,
        "stem_length_mm": lframe_stem_mm(scene),
        "stem_diameter_mm": 3.0,
    }
    job["bodies"] = [{"name": LFRAME_BODY, "parent": None, "shapes": lframe_shapes(scene)}]
    job["markers"] = [
        {"label": lab, "body": LFRAME_BODY, "position_mm": p.tolist(), "normal": [0.0, 0.0, 1.0]}
        for lab, p in zip(lf.labels, lf.local)
    ]
    job["captures"] = [
        {
            "id": LFRAME_CAPTURE,
            "frame": LFRAME_FRAME,
            "cameras": list(names),
            "bodies": {LFRAME_BODY: lf.placement.tolist()},
        }
    ]
    strays = lframe_strays(scene)
    if len(strays):  # stray reflections: loose markers on a shapeless body at the world origin
        job["bodies"].append({"name": STRAY_BODY, "parent": None, "shapes": []})
        job["markers"] += [
            {
                "label": f"{STRAY_BODY}.{j + 1}",
                "body": STRAY_BODY,
                "position_mm": p.tolist(),
                "normal": [0.0, 0.0, 1.0],
            }
            for j, p in enumerate(strays)
        ]
        job["captures"][0]["bodies"][STRAY_BODY] = np.eye(4).tolist()
    return job


def write_calibration_truth(
    scene: Scene, run: Path, wave: WandWave, camera_names: list[str] | None = None
) -> None:
    """RUN/truth/markers/wand.<k>.json, lframe.json, poses and cameras (float64, from rig/;
    world frame: the L-frame's, so its markers are at their L-frame coordinates)."""
    names = camera_names or [c.name for c in scene.cameras.camera]
    rd = RunDir(run)
    write_cameras(scene, run, names)
    Tw = world_from_base(scene)
    Rw, tw = Tw[:3, :3], Tw[:3, 3]
    poses_path = rd.truth_poses
    poses = read_json(poses_path, "truth poses") if poses_path.exists() else {}
    for cid, T, X in zip(wave.ids, wave.poses, wave.markers):
        Xw = X @ Rw.T + tw
        write_json(
            rd.truth_markers(cid),
            {"capture": cid, "markers": {"wand.1": Xw[0].tolist(), "wand.2": Xw[1].tolist()}},
        )
        poses[cid] = {WAND_BODY: (Tw @ T).tolist()}
    lf = lframe(scene)
    world = lf.world @ Rw.T + tw
    lf_truth = {
        "capture": LFRAME_CAPTURE,
        "markers": {lab: p.tolist() for lab, p in zip(lf.labels, world)},
    }
    strays = lframe_strays(scene)
    if len(strays):
        lf_truth["strays"] = (strays @ Rw.T + tw).tolist()
    write_json(rd.truth_markers(LFRAME_CAPTURE), lf_truth)
    poses[LFRAME_CAPTURE] = {LFRAME_BODY: (Tw @ lf.placement).tolist()}
    write_json(poses_path, poses)


def render_calibration(
    scene_path: str,
    run: Path,
    blender: str | None = None,
    samples: int | None = None,
    frames: int | None = None,
    camera_names: list[str] | None = None,
    truth_only: bool = False,
) -> WandWave:
    """Write and run the wand and L-frame jobs into RUN (renders skip existing files: resumable).

    ``frames`` overrides ``[wand] frames`` (tests); returns the wand wave.
    """
    from prs_mocap.stages.render import prepare_run

    run = Path(run)
    scene = prepare_run(scene_path, run)
    wave = wand_wave(scene, frames)
    write_calibration_truth(scene, run, wave, camera_names)
    jobs = [
        ("calib_wand", wand_job(scene, run, wave, samples or scene.wand.samples, camera_names)),
        ("calib_lframe", lframe_job(scene, run, samples or scene.lframe.samples, camera_names)),
    ]
    # every part of both jobs in one pool: the L-frame renders beside the wand's last part
    parts = [p for name, job in jobs for p in write_parts(RunDir(run).job(name), job)]
    if not truth_only:
        run_jobs(parts, blender)
    return wave


def wand_ids(scene: Scene, frames: int | None = None) -> list[str]:
    """Capture ids of the scene's wand wave (without solving the poses)."""
    n = scene.wand.frames if frames is None else frames
    return [f"wand.{k}" for k in range(1, n + 1)]
