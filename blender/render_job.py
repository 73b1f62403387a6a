"""Render one job (see blender/job.py for the schema and outputs).

Run either as
    blender -b --factory-startup --python-exit-code 1 --python blender/render_job.py -- JOB.json
or with the bpy module:
    python blender/render_job.py JOB.json

Exit codes: 0 ok, 2 bad job, 3 output not writable, 1 any other failure.
Existing outputs are skipped, so a killed job can be re-run to finish it.
"""

import os
import re
import sys
from dataclasses import dataclass

HERE = os.path.dirname(os.path.abspath(__file__))
if HERE not in sys.path:
    sys.path.insert(0, HERE)


def parse_args(argv):
    args = argv[argv.index("--") + 1 :] if "--" in argv else argv[1:]
    if len(args) != 1:
        raise UsageError("usage: render_job.py [--] JOB.json (got %r)" % (args,))
    return args[0]


class UsageError(Exception):
    pass


class OutputError(Exception):
    pass


def _check_writable(path):
    try:
        os.makedirs(path, exist_ok=True)
        probe = os.path.join(path, ".write_probe.%d" % os.getpid())
        with open(probe, "w") as f:
            f.write("")
        os.remove(probe)
    except OSError as e:
        raise OutputError("cannot write output directory %s: %s" % (path, e.strerror or e))


_TMP_RE = re.compile(r"^\..+\.tmp(\d+)(\.exr)?$")


def _remove_stale_tmp(folder):
    """Delete temp files left by killed jobs (their pid is gone); keep live ones."""
    if not os.path.isdir(folder):
        return
    for fn in os.listdir(folder):
        m = _TMP_RE.match(fn)
        if not m:
            continue
        pid = int(m.group(1))
        try:
            os.kill(pid, 0)
            alive = pid != os.getpid()
        except ProcessLookupError:
            alive = False
        except OSError:
            alive = True
        if not alive:
            try:
                os.remove(os.path.join(folder, fn))
            except OSError:
                pass


def _region(regions):
    if not regions:
        return "empty"
    area = sum((x1 - x0) * (y1 - y0) for (x0, x1, y0, y1), _n in regions)
    return "%d region%s, %d px" % (len(regions), "" if len(regions) == 1 else "s", area)


@dataclass
class _Built:
    """What a job builds in the scene: the Blender scene, the bodies, marker and camera
    objects (by name), and the materials whose strobe gain each image sets."""

    scene: object
    bodies: dict
    marker_objs: dict
    cam_objs: dict
    strobe_mats: list


def _todo(job):
    """(capture, camera, output EXR, it exists already) of every image of the job."""
    renders = os.path.join(job["run_dir"], "renders")
    todo = []
    for cap in job["captures"]:
        for cam in cap["cameras"]:
            out = os.path.join(renders, cap["id"], cam + ".exr")
            todo.append((cap, cam, out, os.path.exists(out)))
    return todo


def _prepare_outputs(job):
    """Check every output folder is writable (OutputError) and clear stale temp files."""
    run_dir = job["run_dir"]
    renders = os.path.join(run_dir, "renders")
    _check_writable(run_dir)
    for cap in job["captures"]:
        if cap["cameras"]:
            _check_writable(os.path.join(renders, cap["id"]))
            _remove_stale_tmp(os.path.join(renders, cap["id"]))
    if job["write_truth"]:
        _check_writable(os.path.join(run_dir, "truth", "markers"))
    if job["write_visibility"]:
        _check_writable(os.path.join(run_dir, "truth", "visibility"))


def _build(job):
    """A factory-fresh scene with the job's render settings, materials, bodies,
    markers and cameras."""
    import bpy
    import build
    import ir_cameras
    import materials
    import render

    bpy.ops.wm.read_factory_settings(use_empty=True)
    ir_cameras.clear_rect_cache()  # a warm renderer (blender/render_server.py) runs many jobs
    scene = bpy.context.scene
    render.configure(scene, job)
    materials.black_world(scene)
    part_mat = materials.part_material(job["glints"])
    marker_mat = materials.marker_material()
    stem_mat = materials.part_material(False)  # black plastic marker base: no glints
    bodies = build.build_bodies(scene, job, part_mat)
    marker_objs = build.build_markers(
        scene, job, bodies, build.marker_mesh(job, marker_mat, stem_mat)
    )
    cam_objs = ir_cameras.build_cameras(scene, job)
    bpy.context.view_layer.update()
    return _Built(scene, bodies, marker_objs, cam_objs, [part_mat, marker_mat, stem_mat])


def _write_truth(job, built, keyframe):
    """Pose every capture (keyframed when the job saves a .blend) and write its marker
    and visibility truth, then the cameras' and the poses' truth."""
    import build
    import truth

    run_dir = job["run_dir"]
    poses = {}
    for cap in job["captures"]:
        build.pose(
            built.scene, job, built.bodies, cap, keyframe=keyframe, markers=built.marker_objs
        )
        if job["write_truth"]:
            truth.write_json_atomic(
                os.path.join(run_dir, "truth", "markers", cap["id"] + ".json"),
                truth.markers_truth(job, built.marker_objs, cap["id"], cap["hide_markers"]),
            )
            poses[cap["id"]] = truth.poses_truth(job, built.bodies)
        if job["write_visibility"]:
            truth.write_json_atomic(
                os.path.join(run_dir, "truth", "visibility", cap["id"] + ".json"),
                truth.visibility_truth(job, built.cam_objs, built.marker_objs, cap),
            )
    if job["write_truth"]:
        truth.write_json_atomic(
            os.path.join(run_dir, "truth", "cameras.json"),
            truth.cameras_truth(job, built.cam_objs),
        )
        truth.merge_poses(os.path.join(run_dir, "truth", "poses.json"), poses)


def _save_blend(job, built):
    """Save the keyframed scene as the job's .blend file (atomic)."""
    import bpy
    import build
    import render

    build.constant_interpolation(built.bodies)
    if job["captures"]:
        frames = [c["frame"] for c in job["captures"]]
        built.scene.frame_start, built.scene.frame_end = min(frames), max(frames)
    blend = os.path.join(job["run_dir"], job["blend_file"])
    os.makedirs(os.path.dirname(blend), exist_ok=True)
    tmp = os.path.join(os.path.dirname(blend), ".tmp%d.%s" % (os.getpid(), os.path.basename(blend)))
    bpy.ops.wm.save_as_mainfile(filepath=tmp, check_existing=False, copy=True)
    os.replace(tmp, blend)
    render.log("saved %s" % blend)


def _render_image(job, built, cap_id, c, out):
    """Render one image of the posed scene of capture ``cap_id`` by the job's camera
    ``c`` into ``out``; returns (seconds, its regions or None)."""
    import ir_cameras
    import materials
    import render

    scene, cam = built.scene, c["name"]
    scene.camera = built.cam_objs[cam]
    materials.set_strobe_gain(built.strobe_mats, c["strobe"]["strength"])
    scene.cycles.seed = render.image_seed(job["seed"], cap_id, cam)
    W, H = job["resolution"]
    regions = (
        ir_cameras.render_regions(
            scene,
            cam,
            built.cam_objs[cam],
            W,
            H,
            job["samples"],
            job["part_samples"],
            c["strobe"]["strength"],
            job["dark_radiance"],
            job["region_overhead_pixel_samples"],
        )
        if job["regions"]
        else None
    )
    dt = render.timed(
        render.render_regions, scene, regions, out, W, H, job["probe"], job["dark_radiance"]
    )
    return dt, regions


def _render_images(job, built, todo):
    """Render the images not yet present, posing each capture once."""
    import build
    import render

    cams_by_name = {c["name"]: c for c in job["cameras"]}
    n_total = len(todo)
    n_todo = sum(1 for t in todo if not t[3])
    render.log(
        "render_job: %d images, %d to render, %d already present"
        % (n_total, n_todo, n_total - n_todo)
    )
    posed = None
    for k, (cap, cam, out, existed) in enumerate(todo):
        tag = "[%d/%d] %s/%s" % (k + 1, n_total, cap["id"], cam)
        if existed or os.path.exists(out):
            render.log("%s skipped (exists)" % tag)
            continue
        if posed is not cap:
            build.pose(built.scene, job, built.bodies, cap, markers=built.marker_objs)
            posed = cap
        dt, regions = _render_image(job, built, cap["id"], cams_by_name[cam], out)
        render.log(
            "%s %.2f s" % (tag, dt) + ("" if regions is None else " (%s)" % _region(regions))
        )


def run(job_path):
    """Render the job at ``job_path``: check its outputs, build the scene, write the
    truth (and the .blend), then render the missing images; returns 0."""
    from job import load_job

    job = load_job(job_path)
    todo = _todo(job)
    _prepare_outputs(job)
    built = _build(job)
    keyframe = job["blend_file"] is not None
    _write_truth(job, built, keyframe)
    if keyframe:
        _save_blend(job, built)
    _render_images(job, built, todo)
    return 0


def main(argv=None):
    argv = sys.argv if argv is None else argv
    from job import JobError

    try:
        return run(parse_args(argv))
    except UsageError as e:
        sys.stderr.write("render_job: error: %s\n" % e)
        return 2
    except JobError as e:
        sys.stderr.write("render_job: error: bad job: %s\n" % e)
        return 2
    except OutputError as e:
        sys.stderr.write("render_job: error: %s\n" % e)
        return 3


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    if code:
        sys.exit(code)
