"""Render job: parse and validate (stdlib only, no bpy).

A render job is a JSON file written by lab/jobs.py. Units are millimetres and the
world frame is the manipulator base frame (docs/architecture.md); blender/ converts to
metres at this boundary (``MM = 0.001``).

Schema (version 1)::

    {
      "version": 1,
      "run_dir": "/abs/path/RUN",        # outputs go under it (relative paths are
                                          # taken relative to the job file's folder)
      "samples": 32,                      # optional (default DEFAULT_SAMPLES): Cycles samples
                                          # per pixel (fixed: no adaptive sampling, no denoising)
                                          # where a marker can be (its projected bounding box)
      "part_samples": 4,                  # optional (default: samples): Cycles samples of the
                                          # other pixels (IR-dark parts, glints, strobe rings)
      "regions": true,                    # optional (default true): render only the pixels
                                          # meshes can cover (ir_cameras.render_regions); false
                                          # renders every image as one full frame at samples
      "probe": true,                      # optional (default true): a parts region is rendered
                                          # at 1 sample first and at part_samples only near its
                                          # pixels that can reach the sensor (render.PROBE_LEVEL)
      "dark_radiance": 0.004,             # optional (default DEFAULT_DARK_RADIANCE): pixels below
                                          # it cannot reach the sensor; the probe's level, and a
                                          # mesh that stays below it in a camera (an IR-dark part
                                          # without glints, materials.radiance_bound) gets no region
      "region_overhead_pixel_samples": 80000,  # optional (default DEFAULT_REGION_OVERHEAD): the
                                          # cost of one more region, in pixel-samples; two
                                          # regions that save less are rendered as one
      "seed": 2009,                       # base seed; the Cycles seed of one image is
                                          # (seed + crc32("<capture>/<camera>")) mod 2**31
      "resolution": [659, 493],           # [W, H] pixels, 100 %, pixel aspect 1
      "blend_file": "scene.blend" | null, # optional: save RUN/<blend_file> with every
                                          # capture keyframed at capture["frame"]
      "write_truth": true,                # optional (default true): RUN/truth/cameras.json,
                                          # truth/markers/<capture>.json, truth/poses.json
      "write_visibility": true,           # optional (default true): RUN/truth/visibility/
                                          # <capture>.json, {camera: [labels seen]} by ray casts
      "markers_only": false,              # optional (default false): no manipulator meshes
      "glints": true,                     # optional (default true): glossy metal component
                                          # on the IR-dark parts (stray specular blobs)
      "marker": {"diameter_mm": 14.0, "stem_length_mm": 8.0, "stem_diameter_mm": 3.0},
      "bodies": [
        {"name": "rail1", "parent": null | "<body name>",
         "shapes": [
           {"kind": "box", "size_mm": [sx, sy, sz], "matrix": M},
           {"kind": "cylinder", "radius_mm": r, "length_mm": L, "matrix": M}
         ]}                               # M: 4x4 row-major rigid placement of the shape's
      ],                                  # centre in the body frame (mm); a cylinder runs
                                          # along its local +z, centred at its origin
      "markers": [
        {"label": "leg1.2", "body": "leg1",
         "position_mm": [x, y, z],        # sphere centre in the BODY frame
         "normal": [nx, ny, nz]}          # stem direction, body surface -> marker (unit;
      ],                                  # normalised here). The stem runs from
                                          # centre - normal*(stem_length + radius) to the sphere
      "cameras": [
        {"name": "cam1", "lens_mm": 12.0, "sensor_width_mm": 6.5241,
         "shift_x": 0.0, "shift_y": 0.0,  # optional, default 0
         "position_mm": [x, y, z],        # camera centre, world
         "rotation": R_bw,                # 3x3 row-major camera-to-world rotation: its
                                          # columns are the camera's X right, Y up, Z back
         "lens": {"polynomial": [k0, .., k4]},  # optional (default: a perspective camera):
                                          # Cycles' FISHEYE_LENS_POLYNOMIAL, ray angle
                                          # theta = -(k0 + k1 r + .. + k4 r^4) (rad) at sensor
                                          # radius r (mm) from the shifted centre
         "strobe": {"radius_mm": 40.0,    # optional; outer radius of the strobe ring
                    "strength": 1.0}}     # relative strobe intensity: 1.0 gives a marker
      ],                                  # facing the camera at 2 m a peak radiance of 1.0
      "captures": [
        {"id": "phase1.1", "frame": 1,    # frame: unique int >= 0 (keyframe in blend_file)
         "cameras": ["cam1", ...],        # cameras to render for this capture
         "bodies": {"rail1": M, ...},     # 4x4 row-major WORLD matrix (mm) of EVERY body
         "hide_markers": false}           # optional: true renders the capture without any
                                          # marker (the masking capture of the empty volume)
      ]
    }

Matrices are rigid (orthonormal rotation with det +1, translation in mm, last
row 0 0 0 1), checked to 1e-6.

Outputs (see render.py, truth.py):
  RUN/renders/<capture>/<camera>.exr  float32 OpenEXR, channels R, G, B (equal:
      the markers and strobe rings are white; read the mean of R, G, B), linear
      scene radiance (view transform Standard, no look, exposure 0, gamma 1).
  RUN/truth/cameras.json, RUN/truth/markers/<capture>.json, RUN/truth/poses.json.
"""

import json
import math
import os

MM = 0.001  # metres per millimetre

DEFAULT_STROBE = {"radius_mm": 40.0, "strength": 1.0}
# the owner is the scene's [render] samples (rig/scene.py Render.samples, what pipeline/ writes
# into every job); blender/ cannot import rig/, so tests/test_scene.py checks the two agree
DEFAULT_SAMPLES = 32
# radiance below which a pixel never reaches the sensor's simulation: half the
# 0.0083 of the default sensor (reconstruction/sensor.py SensorModel.dark_radiance)
DEFAULT_DARK_RADIANCE = 0.004
# cost of one more render region in pixel-samples (blender/ir_cameras.py
# REGION_OVERHEAD_PIXEL_SAMPLES)
DEFAULT_REGION_OVERHEAD = 80000


class JobError(Exception):
    """A bad render job: the message names the job file and the offending key."""


def _num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


class _Checker:
    def __init__(self, path):
        self.path = path

    def fail(self, key, msg):
        raise JobError("%s: %s: %s" % (self.path, key, msg))

    def get(self, d, key, where, default=KeyError):
        full = "%s.%s" % (where, key) if where else key
        if not isinstance(d, dict):
            self.fail(where or "<top>", "expected an object")
        if key not in d:
            if default is KeyError:
                self.fail(full, "missing key '%s'" % key)
            return default, full
        return d[key], full

    def number(self, d, key, where, default=KeyError, positive=False, nonneg=False):
        v, full = self.get(d, key, where, default)
        if not _num(v):
            self.fail(full, "expected a finite number, got %r" % (v,))
        if positive and not v > 0:
            self.fail(full, "must be > 0, got %r" % (v,))
        if nonneg and not v >= 0:
            self.fail(full, "must be >= 0, got %r" % (v,))
        return float(v)

    def integer(self, d, key, where, default=KeyError, minimum=None):
        v, full = self.get(d, key, where, default)
        if not isinstance(v, int) or isinstance(v, bool):
            self.fail(full, "expected an integer, got %r" % (v,))
        if minimum is not None and v < minimum:
            self.fail(full, "must be >= %d, got %r" % (minimum, v))
        return v

    def string(self, d, key, where, default=KeyError):
        v, full = self.get(d, key, where, default)
        if not isinstance(v, str) or not v:
            self.fail(full, "expected a non-empty string, got %r" % (v,))
        return v

    def name(self, d, key, where, seen, what, file_name=False):
        """d[key]: a non-empty string not in ``seen`` (then added to it); ``file_name``:
        also a plain file name (it names an output file or folder)."""
        v = self.string(d, key, where)
        full = "%s.%s" % (where, key)
        if v in seen:
            self.fail(full, "duplicate %s %r" % (what, v))
        if file_name and ("/" in v or "\\" in v or v.startswith(".")):
            self.fail(full, "%s must be a plain file name, got %r" % (what, v))
        seen.add(v)
        return v

    def boolean(self, d, key, where, default=KeyError):
        v, full = self.get(d, key, where, default)
        if not isinstance(v, bool):
            self.fail(full, "expected true/false, got %r" % (v,))
        return v

    def vector(self, d, key, where, n=3):
        v, full = self.get(d, key, where)
        if not isinstance(v, list) or len(v) != n or not all(_num(x) for x in v):
            self.fail(full, "expected a list of %d numbers" % n)
        return [float(x) for x in v]

    def matrix(self, v, full, n):
        if (
            not isinstance(v, list)
            or len(v) != n
            or not all(isinstance(r, list) and len(r) == n and all(_num(x) for x in r) for r in v)
        ):
            self.fail(full, "expected a %dx%d row-major list of numbers" % (n, n))
        m = [[float(x) for x in r] for r in v]
        rot = [r[:3] for r in m[:3]]
        for i in range(3):
            for j in range(3):
                dot = sum(rot[k][i] * rot[k][j] for k in range(3))
                if abs(dot - (1.0 if i == j else 0.0)) > 1e-6:
                    self.fail(full, "rotation part is not orthonormal (R^T R != I to 1e-6)")
        det = (
            rot[0][0] * (rot[1][1] * rot[2][2] - rot[1][2] * rot[2][1])
            - rot[0][1] * (rot[1][0] * rot[2][2] - rot[1][2] * rot[2][0])
            + rot[0][2] * (rot[1][0] * rot[2][1] - rot[1][1] * rot[2][0])
        )
        if det < 0:
            self.fail(full, "rotation has det -1 (reflection)")
        if n == 4 and any(abs(a - b) > 1e-9 for a, b in zip(m[3], (0.0, 0.0, 0.0, 1.0))):
            self.fail(full, "last row must be [0, 0, 0, 1]")
        return m


def load_job(path):
    """Read and validate a job file; return a normalised dict (see module docstring)."""
    path = os.path.abspath(path)
    try:
        with open(path, "r", encoding="utf-8") as f:
            raw = json.load(f)
    except OSError as e:
        raise JobError("%s: cannot read job file: %s" % (path, e.strerror or e))
    except ValueError as e:
        raise JobError("%s: not valid JSON: %s" % (path, e))
    return validate_job(raw, path)


def _settings(c, raw, path, job):
    """The job's scalar settings (version .. glints, marker) into ``job``."""
    version = c.integer(raw, "version", "")
    if version != 1:
        c.fail("version", "unsupported version %r (expected 1)" % version)
    job["version"] = version
    run_dir = c.string(raw, "run_dir", "")
    if not os.path.isabs(run_dir):
        run_dir = os.path.join(os.path.dirname(path), run_dir)
    job["run_dir"] = os.path.normpath(run_dir)
    job["samples"] = c.integer(raw, "samples", "", DEFAULT_SAMPLES, minimum=1)
    job["part_samples"] = c.integer(raw, "part_samples", "", job["samples"], minimum=1)
    if job["part_samples"] > job["samples"]:
        c.fail(
            "part_samples", "%d is more than samples (%d)" % (job["part_samples"], job["samples"])
        )
    job["regions"] = c.boolean(raw, "regions", "", True)
    job["probe"] = c.boolean(raw, "probe", "", True)
    job["dark_radiance"] = c.number(raw, "dark_radiance", "", DEFAULT_DARK_RADIANCE, nonneg=True)
    job["region_overhead_pixel_samples"] = c.number(
        raw, "region_overhead_pixel_samples", "", DEFAULT_REGION_OVERHEAD, nonneg=True
    )
    job["seed"] = c.integer(raw, "seed", "", minimum=0)
    res, full = c.get(raw, "resolution", "")
    if (
        not isinstance(res, list)
        or len(res) != 2
        or not all(isinstance(x, int) and not isinstance(x, bool) and x > 0 for x in res)
    ):
        c.fail(full, "expected [width, height] positive integers")
    job["resolution"] = [int(res[0]), int(res[1])]
    bf, full = c.get(raw, "blend_file", "", None)
    if bf is not None and (not isinstance(bf, str) or not bf):
        c.fail(full, "expected a file name or null")
    job["blend_file"] = bf
    job["write_truth"] = c.boolean(raw, "write_truth", "", True)
    job["write_visibility"] = c.boolean(raw, "write_visibility", "", True)
    job["markers_only"] = c.boolean(raw, "markers_only", "", False)
    job["glints"] = c.boolean(raw, "glints", "", True)

    mk, _ = c.get(raw, "marker", "")
    job["marker"] = {
        "diameter_mm": c.number(mk, "diameter_mm", "marker", positive=True),
        "stem_length_mm": c.number(mk, "stem_length_mm", "marker", nonneg=True),
        "stem_diameter_mm": c.number(mk, "stem_diameter_mm", "marker", nonneg=True),
    }


def _bodies(c, raw):
    """The bodies in topological order (parents first; cycles rejected) and their names."""
    bodies_raw, full = c.get(raw, "bodies", "")
    if not isinstance(bodies_raw, list):
        c.fail(full, "expected a list")
    bodies = []
    names = set()
    for i, b in enumerate(bodies_raw):
        w = "bodies[%d]" % i
        name = c.name(b, "name", w, names, "body name")
        parent, pfull = c.get(b, "parent", w)
        if parent is not None and not isinstance(parent, str):
            c.fail(pfull, "expected a body name or null")
        shapes_raw, sfull = c.get(b, "shapes", w)
        if not isinstance(shapes_raw, list):
            c.fail(sfull, "expected a list")
        shapes = []
        for j, s in enumerate(shapes_raw):
            sw = "%s.shapes[%d]" % (w, j)
            kind = c.string(s, "kind", sw)
            m, mfull = c.get(s, "matrix", sw)
            shape = {"kind": kind, "matrix": c.matrix(m, mfull, 4)}
            if kind == "box":
                shape["size_mm"] = c.vector(s, "size_mm", sw)
                if not all(x > 0 for x in shape["size_mm"]):
                    c.fail(sw + ".size_mm", "sizes must be > 0")
            elif kind == "cylinder":
                shape["radius_mm"] = c.number(s, "radius_mm", sw, positive=True)
                shape["length_mm"] = c.number(s, "length_mm", sw, positive=True)
            else:
                c.fail(sw + ".kind", "unknown shape kind %r (box, cylinder)" % kind)
            shapes.append(shape)
        bodies.append({"name": name, "parent": parent, "shapes": shapes})
    for i, b in enumerate(bodies):
        if b["parent"] is not None and b["parent"] not in names:
            c.fail("bodies[%d].parent" % i, "unknown body %r" % b["parent"])
    # topological order (parents first), rejecting cycles
    by_name = {b["name"]: b for b in bodies}
    order, state = [], {}

    def visit(n, chain):
        if state.get(n) == 2:
            return
        if state.get(n) == 1:
            c.fail("bodies", "parent cycle: %s" % " -> ".join(chain + [n]))
        state[n] = 1
        p = by_name[n]["parent"]
        if p is not None:
            visit(p, chain + [n])
        state[n] = 2
        order.append(by_name[n])

    for b in bodies:
        visit(b["name"], [])
    return order, names


def _markers(c, raw, names):
    """The markers, each on a known body, normals normalised."""
    markers_raw, full = c.get(raw, "markers", "")
    if not isinstance(markers_raw, list):
        c.fail(full, "expected a list")
    markers, labels = [], set()
    for i, m in enumerate(markers_raw):
        w = "markers[%d]" % i
        label = c.name(m, "label", w, labels, "marker label")
        body = c.string(m, "body", w)
        if body not in names:
            c.fail(w + ".body", "unknown body %r" % body)
        pos = c.vector(m, "position_mm", w)
        nrm = c.vector(m, "normal", w)
        ln = math.sqrt(sum(x * x for x in nrm))
        if ln < 1e-9:
            c.fail(w + ".normal", "zero vector")
        markers.append(
            {"label": label, "body": body, "position_mm": pos, "normal": [x / ln for x in nrm]}
        )
    return markers


def _cameras(c, raw):
    """The cameras (strobe and optional lens polynomial checked) and their names."""
    cams_raw, full = c.get(raw, "cameras", "")
    if not isinstance(cams_raw, list) or not cams_raw:
        c.fail(full, "expected a non-empty list")
    cams, cam_names = [], set()
    for i, cm in enumerate(cams_raw):
        w = "cameras[%d]" % i
        name = c.name(cm, "name", w, cam_names, "camera name", file_name=True)
        rot, rfull = c.get(cm, "rotation", w)
        strobe_raw, sfull = c.get(cm, "strobe", w, dict(DEFAULT_STROBE))
        strobe = {
            "radius_mm": c.number(
                strobe_raw, "radius_mm", sfull, DEFAULT_STROBE["radius_mm"], positive=True
            ),
            "strength": c.number(
                strobe_raw, "strength", sfull, DEFAULT_STROBE["strength"], nonneg=True
            ),
        }
        lens_raw, lfull = c.get(cm, "lens", w, None)
        lens = None
        if lens_raw is not None:
            poly = c.vector(lens_raw, "polynomial", lfull, n=5)
            if not poly[1] < 0:
                c.fail(
                    lfull + ".polynomial",
                    "expected k1 < 0 (theta = -(k0 + k1 r + ...)), got %r" % poly[1],
                )
            lens = {"polynomial": poly}
        cams.append(
            {
                "lens": lens,
                "name": name,
                "lens_mm": c.number(cm, "lens_mm", w, positive=True),
                "sensor_width_mm": c.number(cm, "sensor_width_mm", w, positive=True),
                "shift_x": c.number(cm, "shift_x", w, 0.0),
                "shift_y": c.number(cm, "shift_y", w, 0.0),
                "position_mm": c.vector(cm, "position_mm", w),
                "rotation": c.matrix(rot, rfull, 3),
                "strobe": strobe,
            }
        )
    return cams, cam_names


def _captures(c, raw, names, cam_names):
    """The captures: unique ids and frames, known cameras, a world matrix for every body."""
    caps_raw, full = c.get(raw, "captures", "")
    if not isinstance(caps_raw, list):
        c.fail(full, "expected a list")
    caps, ids, frames = [], set(), set()
    for i, cp in enumerate(caps_raw):
        w = "captures[%d]" % i
        cid = c.name(cp, "id", w, ids, "capture id", file_name=True)
        frame = c.integer(cp, "frame", w, minimum=0)
        if frame in frames:
            c.fail(w + ".frame", "duplicate frame %d" % frame)
        frames.add(frame)
        cl, clfull = c.get(cp, "cameras", w)
        if not isinstance(cl, list) or not all(isinstance(x, str) for x in cl):
            c.fail(clfull, "expected a list of camera names")
        for x in cl:
            if x not in cam_names:
                c.fail(clfull, "unknown camera %r" % x)
        if len(set(cl)) != len(cl):
            c.fail(clfull, "duplicate camera names")
        bm, bfull = c.get(cp, "bodies", w)
        if not isinstance(bm, dict):
            c.fail(bfull, "expected an object {body: 4x4 matrix}")
        poses = {}
        for n in names:
            if n not in bm:
                c.fail(
                    "%s.%s" % (bfull, n), "missing key '%s' (every body needs a world matrix)" % n
                )
            poses[n] = c.matrix(bm[n], "%s.%s" % (bfull, n), 4)
        for n in bm:
            if n not in names:
                c.fail("%s.%s" % (bfull, n), "unknown body %r" % n)
        hide = c.boolean(cp, "hide_markers", w, False)
        caps.append(
            {"id": cid, "frame": frame, "cameras": list(cl), "bodies": poses, "hide_markers": hide}
        )
    return caps


def validate_job(raw, path="<job>"):
    """Check a parsed job against the schema of the module docstring; return it
    normalised (defaults filled, bodies parents-first).  A problem raises
    JobError naming the job file and the key."""
    c = _Checker(path)
    if not isinstance(raw, dict):
        c.fail("<top>", "expected a JSON object")
    job = {"job_file": path}
    _settings(c, raw, path, job)
    job["bodies"], names = _bodies(c, raw)
    job["markers"] = _markers(c, raw, names)
    job["cameras"], cam_names = _cameras(c, raw)
    job["captures"] = _captures(c, raw, names, cam_names)
    return job
