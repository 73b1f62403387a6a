"""Ground truth written from rig/ (RUN/truth): read only by `evaluate` and tests.

Blender writes cameras.json, markers/ and poses.json itself when it renders
(from the Blender scene, which pins the camera conventions); the pipeline's jobs
leave that off and write every file from rig/ in float64.  All truth is in the
world frame (the L-frame's, prs_mocap.rig.calibration_objects.world_from_base); Blender
renders in the base frame.
"""

from __future__ import annotations

from pathlib import Path

from prs_mocap.common.io import read_json, write_json
from prs_mocap.common.rundir import RunDir
from prs_mocap.rig.calibration_objects import world_from_base
from prs_mocap.rig.drawn_cameras import drawn_by_name
from prs_mocap.rig.scene import Scene
from prs_mocap.rig.truth import truth_parameters

from prs_mocap.lab.jobs import Lab


def write_parameters(lab: Lab, run: Path) -> None:
    write_json(
        RunDir(run).truth_parameters, truth_parameters(lab.built, world_from_base(lab.scene))
    )


def write_cameras(scene: Scene, run: Path, camera_names: list[str]) -> None:
    """RUN/truth/cameras.json: the drawn cameras in the world frame (best OpenCV fit
    plus the exact rendered lens, rig/drawn_cameras.py)."""
    drawn, Tw = drawn_by_name(scene), world_from_base(scene)
    write_json(RunDir(run).truth_cameras, [drawn[n].truth_dict(Tw) for n in camera_names])


def write_truth(lab: Lab, run: Path, capture_ids: list[str], camera_names: list[str]) -> None:
    """cameras.json, markers/<capture>.json and poses.json (world frame) for the given captures."""
    rd = RunDir(run)
    write_cameras(lab.scene, run, camera_names)
    Tw = world_from_base(lab.scene)
    poses_path = rd.truth_poses
    poses = read_json(poses_path, "truth poses") if poses_path.exists() else {}
    for cid in capture_ids:
        c = lab.capture(cid)
        T = {b: Tw @ M for b, M in lab.transforms(c).items()}
        markers = {} if c.kind == "mask" else lab.markers.world_dict(T)
        write_json(rd.truth_markers(cid), {"capture": cid, "markers": markers})
        poses[cid] = {b: M.tolist() for b, M in T.items()}
    write_json(poses_path, poses)
    write_parameters(lab, run)
