"""Ground-truth export, read back from the evaluated Blender scene (mm, world frame)."""

import json
import os

import bpy
import numpy as np

from job import MM
import cameras


def write_json_atomic(path, obj):
    d = os.path.dirname(path)
    os.makedirs(d, exist_ok=True)
    tmp = os.path.join(d, ".%s.tmp%d" % (os.path.basename(path), os.getpid()))
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(obj, f, indent=1, sort_keys=False)
        f.write("\n")
    os.replace(tmp, path)


def _evaluated(obj):
    dg = bpy.context.evaluated_depsgraph_get()
    return obj.evaluated_get(dg)


def cameras_truth(job, cam_objs):
    W, H = job["resolution"]
    return [cameras.truth_camera(c["name"], _evaluated(cam_objs[c["name"]]), W, H)
            for c in job["cameras"]]


def markers_truth(job, marker_objs, capture_id):
    out = {}
    for m in job["markers"]:
        p = np.array(_evaluated(marker_objs[m["label"]]).matrix_world.translation, dtype=np.float64) / MM
        out[m["label"]] = [float(x) for x in p]
    return {"capture": capture_id, "markers": out}


def poses_truth(job, body_objs):
    out = {}
    for b in job["bodies"]:
        a = np.array(_evaluated(body_objs[b["name"]]).matrix_world, dtype=np.float64)
        a[:3, 3] /= MM
        out[b["name"]] = a.tolist()
    return out


def merge_poses(path, new):
    """new: {capture: {body: 4x4}}; keeps other captures already in the file."""
    data = {}
    if os.path.exists(path):
        try:
            with open(path, "r", encoding="utf-8") as f:
                data = json.load(f)
        except (OSError, ValueError):
            data = {}
        if not isinstance(data, dict):
            data = {}
    data.update(new)
    write_json_atomic(path, data)
