"""Ground-truth export, read back from the evaluated Blender scene (mm, world frame)."""

import json
import os

import bpy
import numpy as np

from job import MM
import ir_cameras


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
    return [
        ir_cameras.truth_camera(c["name"], _evaluated(cam_objs[c["name"]]), W, H)
        for c in job["cameras"]
    ]


def markers_truth(job, marker_objs, capture_id, hidden=False):
    out = {}
    for m in [] if hidden else job["markers"]:
        p = (
            np.array(_evaluated(marker_objs[m["label"]]).matrix_world.translation, dtype=np.float64)
            / MM
        )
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


def visibility_truth(job, cam_objs, marker_objs, capture):
    """{camera: [labels]} of the markers whose centre each camera sees unoccluded.

    A marker counts as seen when the ray from the camera centre to the marker
    centre first hits that marker's own sphere and the centre projects inside
    the image.  (Partly occluded markers can still count; evaluation uses this
    to tell a miss from a marker no two cameras could see.)
    """
    if capture.get("hide_markers"):
        return {"capture": capture["id"], "cameras": {c: [] for c in capture["cameras"]}}
    from mathutils import Vector

    dg = bpy.context.evaluated_depsgraph_get()
    scene = bpy.context.scene
    W, H = job["resolution"]
    by_obj = {ob.name: lab for lab, ob in marker_objs.items()}
    out = {}
    for name in capture["cameras"]:
        cam = ir_cameras.truth_camera(name, _evaluated(cam_objs[name]), W, H)
        R, t = (np.array(cam[k]) for k in ("R", "t"))
        C = np.array(_evaluated(cam_objs[name]).matrix_world.translation, dtype=np.float64)
        seen = []
        for lab, ob in marker_objs.items():
            X = np.array(_evaluated(ob).matrix_world.translation, dtype=np.float64)
            pc = R @ (X / MM) + t
            if pc[2] <= 0:
                continue
            u, v = ir_cameras.project_camera_points(cam, pc[None])[0]
            if not (-0.5 <= u <= W - 0.5 and -0.5 <= v <= H - 0.5):
                continue
            d = X - C
            dist = float(np.linalg.norm(d))
            hit, _, _, _, obj, _ = scene.ray_cast(
                dg, Vector(C.tolist()), Vector((d / dist).tolist()), distance=dist
            )
            if hit and obj is not None and by_obj.get(obj.name) == lab:
                seen.append(lab)
        out[name] = seen
    return {"capture": capture["id"], "cameras": out}
