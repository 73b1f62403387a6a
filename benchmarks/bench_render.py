"""Render cost and centroid accuracy of blender/render_job.py.

    .venv/bin/python benchmarks/bench_render.py [--runtime bpy|blender] [--samples 32]
        [--part-samples 4] [--curve 4,8,16,32,64,128] [--captures 2] [--skip-cost] [--skip-curve]

1. Seconds per camera-frame at 659 x 493 (median over the images of a job, the
   first image of each job excluded as warm-up), in one run for each of three
   ways of rendering (full frame; the regions meshes can cover, all at
   --samples; the regions with the parts at --part-samples, the pipeline's
   default), with the speed-up over the full frame, for
   - a manipulator-like scene (3 rails, carriages, legs, platform, base; 24 markers,
     the paper's Figure 4 layout; 8 cameras on a 2.2 m ring; glints on), target 0.6 s
   - the same markers without manipulator meshes (markers_only), target 0.2 s
2. Centroid error (intensity-weighted centroid vs projection of the true marker
   centre, isolated blobs) vs Cycles samples on a markers-only grid that fills
   the image (98 markers, off-axis up to the corners, depth 1.7-2.4 m), plus the
   manipulator scene's markers.
"""

import argparse
import json
import math
import os
import re
import statistics
import tempfile

import numpy as np

from prs_mocap.lab.render_check import grid_job, load_truth_cameras, match_markers, read_exr

from _common import run_render_job

TIME_RE = re.compile(r"^\[(\d+)/(\d+)\] (\S+)/(\S+) ([0-9.]+) s")


def T(R=None, p=(0.0, 0.0, 0.0)):
    m = np.eye(4)
    if R is not None:
        m[:3, :3] = R
    m[:3, 3] = p
    return m


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def look_at(C, target):
    C, target = np.asarray(C, float), np.asarray(target, float)
    back = (C - target) / np.linalg.norm(C - target)
    right = np.cross([0.0, 0.0, 1.0], back)
    right /= np.linalg.norm(right)
    return np.column_stack([right, np.cross(back, right), back])


def L(m):
    return [[float(v) for v in r] for r in np.asarray(m)]


LEG_MM, R_P_MM, Q_HOME_MM = 306.555, 82.8996, 60.0  # leg length, platform joint radius, home q
RAIL_ANGLES = (0.0, math.radians(240), math.radians(120))  # rail i's radial direction
UP = [0.0, 0.0, 1.0]


def _cylinder(radius_mm, length_mm, matrix):
    return {"kind": "cylinder", "radius_mm": radius_mm, "length_mm": length_mm, "matrix": L(matrix)}


def _body(name, parent, shape):
    return {"name": name, "parent": parent, "shapes": [shape]}


def _marker(label, body, position_mm, normal):
    return {"label": label, "body": body, "position_mm": position_mm, "normal": normal}


def _leg_bodies(n):
    """Rail n, its carriage and its leg (leg frame: z along the leg)."""
    return [
        _body(
            "rail%d" % n,
            None,
            {"kind": "box", "size_mm": [420.0, 50.0, 30.0], "matrix": L(T(p=(0, 0, -15.0)))},
        ),
        _body(
            "carriage%d" % n,
            "rail%d" % n,
            {"kind": "box", "size_mm": [70.0, 70.0, 30.0], "matrix": L(T(p=(0, 0, 15.0)))},
        ),
        _body("leg%d" % n, "carriage%d" % n, _cylinder(12.0, LEG_MM, T(p=(0, 0, LEG_MM / 2)))),
    ]


def _leg_markers(n):
    """2 markers on rail n, 2 on its carriage, 3 along its leg (leg frame: x
    perpendicular to the leg, on its outward/up side)."""
    rail = [
        _marker("rail%d.%d" % (n, j + 1), "rail%d" % n, [x, 0.0, 15.0], UP)
        for j, x in enumerate((-180.0, 180.0))
    ]
    carriage = [
        _marker("carriage%d.%d" % (n, j + 1), "carriage%d" % n, [0.0, y, 45.0], UP)
        for j, y in enumerate((-22.0, 22.0))
    ]
    leg = [
        _marker(
            "leg%d.%d" % (n, j + 1), "leg%d" % n, [12.0 + 15.0, 0.0, u * LEG_MM], [1.0, 0.0, 0.0]
        )
        for j, u in enumerate((0.25, 0.5, 0.75))
    ]
    return rail + carriage + leg


def _pose(k):
    """Body poses {name: 4x4} of capture k: q_i = home + 30 sin(k + i) mm."""
    q = [Q_HOME_MM + 30.0 * math.sin(k + i) for i in range(3)]
    poses = {"base": T(), "platform": None}
    S = []
    for i in range(3):
        n = i + 1
        Rz = rot_z(RAIL_ANGLES[i])
        rail_c = 344.545 - 60.0
        carriage_r = 344.545 - q[i]
        poses["rail%d" % n] = T(Rz, Rz @ [rail_c, 0, 0])
        poses["carriage%d" % n] = T(Rz, Rz @ [carriage_r, 0, 0])
        dx = carriage_r - R_P_MM
        tilt = math.asin(max(-1.0, min(1.0, dx / LEG_MM)))
        # leg local z tilted toward the centre; local x points outward/up
        poses["leg%d" % n] = T(Rz @ rot_y(-tilt), Rz @ [carriage_r, 0, 0])
        S.append(LEG_MM * math.cos(tilt))
    poses["platform"] = T(p=(0, 0, float(np.mean(S))))
    return poses


def _ring_cameras():
    """8 cameras on a 2.2 m ring at 1.2 / 1.7 m height, aimed at (0, 0, 120) mm."""
    cams = []
    for c in range(8):
        a = 2 * math.pi * c / 8 + 0.2
        C = [2200.0 * math.cos(a), 2200.0 * math.sin(a), 1200.0 if c % 2 else 1700.0]
        cams.append(
            {
                "name": "cam%d" % (c + 1),
                "lens_mm": 12.0,
                "sensor_width_mm": 6.5241,
                "position_mm": C,
                "rotation": L(look_at(C, [0.0, 0.0, 120.0])),
                "strobe": {"radius_mm": 40.0, "strength": 1.0},
            }
        )
    return cams


def manipulator_job(run_dir, samples, markers_only=False, n_captures=2):
    """3-PRS-like scene: rail i along radial direction at 0/240/120 deg; 24 markers
    (the paper's Figure 4 layout), n_captures poses, 8 ring cameras."""
    bodies = [
        _body("base", None, _cylinder(420.0, 20.0, T(p=(0, 0, -50.0)))),
        _body("platform", None, _cylinder(100.0, 15.0, T())),
    ]
    markers = [
        _marker(
            "platform.%d" % (j + 1),
            "platform",
            [60.0 * math.cos(a), 60.0 * math.sin(a), 22.5],
            UP,
        )
        for j, a in enumerate((math.pi / 3, math.pi, -math.pi / 3))
    ]
    for n in (1, 2, 3):
        bodies += _leg_bodies(n)
        markers += _leg_markers(n)
    cams = _ring_cameras()
    caps = [
        {
            "id": "bench.%d" % (k + 1),
            "frame": k + 1,
            "cameras": [c["name"] for c in cams],
            "bodies": {b: L(m) for b, m in _pose(k).items()},
        }
        for k in range(n_captures)
    ]
    return {
        "version": 1,
        "run_dir": run_dir,
        "samples": samples,
        "seed": 2009,
        "resolution": [659, 493],
        "blend_file": None,
        "write_truth": True,
        "markers_only": markers_only,
        "glints": True,
        "marker": {"diameter_mm": 14.0, "stem_length_mm": 8.0, "stem_diameter_mm": 3.0},
        "bodies": bodies,
        "markers": markers,
        "cameras": cams,
        "captures": caps,
    }


def run(runtime, job, workdir):
    """Render job; the seconds of each image, as the render job prints them."""
    p = run_render_job(runtime, job, workdir)
    return [float(m.group(5)) for m in (TIME_RE.match(ln) for ln in p.stdout.splitlines()) if m]


def centroid_stats(run_dir):
    """(isolated markers, RMS px, max px) of the centroid errors over a run's renders."""
    cams = load_truth_cameras(os.path.join(run_dir, "truth", "cameras.json"))
    r = []
    renders = os.path.join(run_dir, "renders")
    for cap in sorted(os.listdir(renders)):
        with open(os.path.join(run_dir, "truth", "markers", cap + ".json")) as f:
            mk = json.load(f)["markers"]
        for fn in sorted(os.listdir(os.path.join(renders, cap))):
            # isolated, not partly occluded (blob area >= 90 % of the expected disc)
            e, _ = match_markers(
                read_exr(os.path.join(renders, cap, fn)),
                cams[fn[:-4]],
                mk,
                marker_diameter_mm=14.0,
                min_area_frac=0.9,
            )
            r += [math.hypot(*v) for v in e.values()]
    r = np.array(r)
    return (
        len(r),
        float(np.sqrt(np.mean(r**2))) if len(r) else float("nan"),
        float(r.max()) if len(r) else float("nan"),
    )


def cost(a, tmp):
    """Part 1: seconds per camera-frame of the three ways of rendering, both scenes."""
    samples = a.samples
    modes = (
        ("full frame", {"regions": False}),
        ("regions", {}),
        ("regions, parts %d" % a.part_samples, {"part_samples": min(a.part_samples, samples)}),
    )
    for label, mo, target in (("manipulator", False, 0.6), ("markers-only", True, 0.2)):
        ref = None
        for mode, over in modes:
            d = os.path.join(tmp, label + "_" + str(len(mode)))
            job = manipulator_job(os.path.join(d, "RUN"), samples, mo, a.captures)
            job.update(over)
            times = run(a.runtime, job, d)
            med = statistics.median(times[1:] if len(times) > 2 else times)
            ref = ref or med
            n, rms, mx = centroid_stats(os.path.join(d, "RUN"))
            print(
                "cost %-12s samples %3d, %-17s: %.3f s / camera-frame (median of %d; "
                "min %.3f, max %.3f; target %.1f s; x%.1f faster than full frame)  "
                "centroids: %d isolated, RMS %.4f px, max %.4f px"
                % (
                    label,
                    samples,
                    mode,
                    med,
                    len(times),
                    min(times),
                    max(times),
                    target,
                    ref / med,
                    n,
                    rms,
                    mx,
                )
            )


def curve(a, tmp):
    """Part 2: centroid error against Cycles samples on the markers-only grid."""
    print("centroid error vs samples (markers-only grid, 98 markers over the whole image):")
    for s in [int(x) for x in a.curve.split(",") if x]:
        d = os.path.join(tmp, "curve%d" % s)
        job = grid_job(os.path.join(d, "RUN"))
        job["samples"] = s
        job["captures"][0]["cameras"] = ["cam1"]
        times = run(a.runtime, job, d)
        n, rms, mx = centroid_stats(os.path.join(d, "RUN"))
        print(
            "  samples %4d: RMS %.4f px  max %.4f px  (n=%d)  %.2f s/frame"
            % (s, rms, mx, n, times[0])
        )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runtime", choices=["bpy", "blender"], default="bpy")
    ap.add_argument(
        "--samples",
        type=int,
        default=32,
        help="samples for the cost runs (default: the scenes' [render] samples)",
    )
    ap.add_argument(
        "--part-samples",
        type=int,
        default=4,
        help="samples of the parts' regions (default: [render] part_samples)",
    )
    ap.add_argument("--curve", default="4,8,16,32,64,128")
    ap.add_argument("--captures", type=int, default=2)
    ap.add_argument("--skip-cost", action="store_true")
    ap.add_argument("--skip-curve", action="store_true")
    a = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="bench_render_")
    print("runtime %s, %d cores, work dir %s" % (a.runtime, os.cpu_count(), tmp))
    if not a.skip_cost:
        cost(a, tmp)
    if not a.skip_curve:
        curve(a, tmp)


if __name__ == "__main__":
    main()
