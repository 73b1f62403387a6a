"""Generate tests/data/tiny_job.json (hand-made render job, schema of blender/job.py).

A rail, a carriage on it, a leg on the carriage, a platform and a base; 9
markers; 2 cameras about 2 m away; 2 captures (the carriage moves 40 mm).
Run: python tests/data/make_tiny_job.py  (writes next to this file).
"""

import json
import math
import os

import numpy as np


def T(x=0.0, y=0.0, z=0.0, R=None):
    m = np.eye(4)
    if R is not None:
        m[:3, :3] = R
    m[:3, 3] = (x, y, z)
    return m


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def look_at(C, target):
    """R_bw with camera -Z toward target and +Y roughly world +z."""
    C, target = np.asarray(C, float), np.asarray(target, float)
    back = C - target
    back /= np.linalg.norm(back)
    right = np.cross([0.0, 0.0, 1.0], back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    return np.column_stack([right, up, back])


def L(m):
    return [[float(v) for v in r] for r in np.asarray(m)]


def main():
    leg_tilt = math.atan2(284.0 - 83.0, 230.0)         # leg from carriage (x=284, z=0) to platform edge
    leg_len = math.hypot(284.0 - 83.0, 230.0)
    bodies = [
        {"name": "base", "parent": None,
         "shapes": [{"kind": "cylinder", "radius_mm": 120.0, "length_mm": 20.0, "matrix": L(T(z=-30.0))}]},
        {"name": "rail1", "parent": None,
         "shapes": [{"kind": "box", "size_mm": [400.0, 40.0, 20.0], "matrix": L(T(z=-10.0))}]},
        {"name": "carriage1", "parent": "rail1",
         "shapes": [{"kind": "box", "size_mm": [60.0, 60.0, 20.0], "matrix": L(T(z=10.0))}]},
        {"name": "leg1", "parent": "carriage1",
         # leg frame at the carriage's revolute axis; cylinder centred half way, tilted toward -x
         "shapes": [{"kind": "cylinder", "radius_mm": 10.0, "length_mm": leg_len,
                     "matrix": L(T(-(284.0 - 83.0) / 2, 0.0, 230.0 / 2 + 20.0, rot_y(-leg_tilt)))}]},
        {"name": "platform", "parent": None,
         "shapes": [{"kind": "cylinder", "radius_mm": 90.0, "length_mm": 15.0, "matrix": L(T())}]},
    ]
    up = [0.0, 0.0, 1.0]
    axis = np.array([-math.sin(leg_tilt), 0.0, math.cos(leg_tilt)])   # leg axis in the leg frame
    n_up = np.array([math.cos(leg_tilt), 0.0, math.sin(leg_tilt)])    # perpendicular, upward

    def leg_marker(label, u):
        p = np.array([0.0, 0.0, 20.0]) + u * leg_len * axis + (10.0 + 8.0 + 7.0) * n_up
        return {"label": label, "body": "leg1", "position_mm": [float(v) for v in p],
                "normal": [float(v) for v in n_up]}

    markers = [
        {"label": "platform.1", "body": "platform", "position_mm": [60.0, 0.0, 22.5], "normal": up},
        {"label": "platform.2", "body": "platform", "position_mm": [-30.0, 52.0, 22.5], "normal": up},
        {"label": "platform.3", "body": "platform", "position_mm": [-30.0, -52.0, 22.5], "normal": up},
        leg_marker("leg1.1", 0.3), leg_marker("leg1.2", 0.75),
        {"label": "carriage1.1", "body": "carriage1", "position_mm": [20.0, 20.0, 35.0], "normal": up},
        {"label": "carriage1.2", "body": "carriage1", "position_mm": [20.0, -20.0, 35.0], "normal": up},
        {"label": "rail1.1", "body": "rail1", "position_mm": [180.0, 0.0, 15.0], "normal": up},
        {"label": "rail1.2", "body": "rail1", "position_mm": [-180.0, 0.0, 15.0], "normal": up},
    ]
    target = [100.0, 0.0, 100.0]
    cams = []
    for name, C, sx, sy in (("cam1", [1500.0, -1300.0, 1100.0], 0.0, 0.0),
                            ("cam2", [-700.0, 1700.0, 1300.0], 0.02, -0.015)):
        cams.append({"name": name, "lens_mm": 12.0, "sensor_width_mm": 6.5241,
                     "shift_x": sx, "shift_y": sy, "position_mm": C,
                     "rotation": L(look_at(C, target)),
                     "strobe": {"radius_mm": 40.0, "strength": 1.0}})
    caps = []
    for k, q in enumerate((0.0, -40.0)):
        # leg pivots so that its top stays on the platform rim
        tilt = math.asin((284.0 - q - 83.0) / leg_len)
        z_top = leg_len * math.cos(tilt)
        poses = {
            "base": T(),
            "rail1": T(250.0, 0.0, 0.0),
            "carriage1": T(250.0 + 34.0 - q, 0.0, 0.0),
            "leg1": T(250.0 + 34.0 - q, 0.0, 0.0, rot_y(-(tilt - leg_tilt))),
            "platform": T(0.0, 0.0, z_top),
        }
        caps.append({"id": "phase1.%d" % (k + 1), "frame": k + 1, "cameras": ["cam1", "cam2"],
                     "bodies": {n: L(m) for n, m in poses.items()}})
    job = {"version": 1, "run_dir": "RUN", "samples": 32, "seed": 2009,
           "resolution": [659, 493], "blend_file": None, "write_truth": True,
           "markers_only": False, "glints": True,
           "marker": {"diameter_mm": 14.0, "stem_length_mm": 8.0, "stem_diameter_mm": 3.0},
           "bodies": bodies, "markers": markers, "cameras": cams, "captures": caps}
    out = os.path.join(os.path.dirname(os.path.abspath(__file__)), "tiny_job.json")
    with open(out, "w") as f:
        json.dump(job, f, indent=1)
        f.write("\n")
    print("wrote", out)


if __name__ == "__main__":
    main()
