"""Ground truth written from rig/ (RUN/truth): read only by `evaluate` and tests.

Blender writes cameras.json, markers/ and poses.json itself when it renders
(from the Blender scene, which pins the camera conventions); ``--truth-only``
writes the same files from rig/ without rendering.  parameters.json always
comes from here.
"""
from __future__ import annotations

from pathlib import Path

from rig.truth import truth_parameters

from .fileio import read_json, write_json
from .jobs import Lab, nominal_camera


def write_parameters(lab: Lab, run: Path) -> None:
    write_json(run / "truth" / "parameters.json", truth_parameters(lab.built))


def write_truth(lab: Lab, run: Path, capture_ids: list[str], camera_names: list[str]) -> None:
    """cameras.json, markers/<capture>.json and poses.json for the given captures."""
    truth = run / "truth"
    specs = {c.name: c for c in lab.scene.cameras.camera}
    write_json(truth / "cameras.json", [nominal_camera(specs[n], lab.scene).to_dict() for n in camera_names])
    poses_path = truth / "poses.json"
    poses = read_json(poses_path, "truth poses") if poses_path.exists() else {}
    for cid in capture_ids:
        c = lab.capture(cid)
        T = lab.transforms(c)
        markers = {} if c.kind == "mask" else lab.markers.world_dict(T)
        write_json(truth / "markers" / f"{cid}.json", {"capture": cid, "markers": markers})
        poses[cid] = {b: M.tolist() for b, M in T.items()}
    write_json(poses_path, poses)
    write_parameters(lab, run)
