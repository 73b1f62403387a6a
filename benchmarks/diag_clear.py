"""Diagnostic (evaluation only): per-view centroid errors (from benchmarks/diag_views.py)
against the clearance of the design bodies and their glints (reconstruction/occlusion.py).

    python benchmarks/diag_clear.py RUN VIEWS.json
"""

import json, sys
from pathlib import Path
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from prs_mocap.cameras.model import load_cameras
from prs_mocap.reconstruction.occlusion import Solid, clearance_mm
from prs_mocap.rig.bodies import body_transforms, shapes
from prs_mocap.rig.design import load_run_design
from prs_mocap.rig.kinematics import forward

run = Path(sys.argv[1])
rows = json.load(open(sys.argv[2]))
design = load_run_design(run)
g = design.geometry
cams = (
    {c.name: c for c in load_cameras(run / "cameras" / "estimated.json")}
    if (run / "cameras/estimated.json").exists()
    else {c.name: c for c in load_cameras(run / "truth/cameras.json")}
)
shp = shapes(design.scene, g)
r = design.scene.markers.diameter_mm / 2


def solids(cap):
    T = body_transforms(g, cap.q, forward(g, cap.q, check=False))
    out = []
    for b, lst in shp.items():
        for s in lst:
            M = T[b] @ s.matrix
            half = (
                np.array(s.size_mm) / 2
                if s.kind == "box"
                else np.array([s.radius_mm, s.length_mm / 2])
            )
            out.append(Solid(s.kind, M, half))
    return out


truthX = {}
res = []
bycap = {}
for row in rows:
    bycap.setdefault(row[0], []).append(row)
for cid, rr in bycap.items():
    cap = design.capture(cid)
    tm = json.loads((run / "truth/markers" / f"{cid}.json").read_text())["markers"]
    S = solids(cap)
    for row in rr:
        if row[6] <= 20:
            continue
        c = cams[row[1]]
        cl = clearance_mm(c.center[None], np.array([tm[row[2]]]), r, S)[0, 0]
        res.append((row[2].split(".")[0].rstrip("123"), np.hypot(row[3], row[4]), cl))
res = np.array([(0 if b == "platform" else 1 if b == "leg" else 2, e, cl) for b, e, cl in res])
e, cl = res[:, 1], res[:, 2]
for lo, hi in [(-99, 0), (0, 1), (1, 2), (2, 3), (3, 5), (5, 10), (10, 1e9)]:
    m = (cl >= lo) & (cl < hi)
    if m.any():
        print(
            f"clearance {lo:>4}..{hi:<6}: n={m.sum():5d} err RMS {np.sqrt(np.mean(e[m] ** 2)):.4f} p90 {np.percentile(e[m], 90):.4f} share>0.02 {np.mean(e[m] > 0.02):.3f}"
        )
big = (cl >= 5) & (e > 0.02)
print(
    "clearance >= 5 and err > 0.02 px by body (0 platform 1 leg 2 other):",
    np.bincount(res[big, 0].astype(int), minlength=3),
    "of",
    np.bincount(res[cl >= 5, 0].astype(int), minlength=3),
)
for b in range(3):
    m = (cl >= 5) & (res[:, 0] == b)
    print(
        b,
        f"RMS {np.sqrt(np.mean(e[m] ** 2)):.4f}  RMS without >0.1 px: {np.sqrt(np.mean(e[m & (e < 0.1)] ** 2)):.4f}  n>0.1: {(e[m] > 0.1).sum()}",
    )
from prs_mocap.reconstruction.occlusion import glint_clearance_mm

gl = []
for cid, rr in bycap.items():
    cap = design.capture(cid)
    tm = json.loads((run / "truth/markers" / f"{cid}.json").read_text())["markers"]
    S = solids(cap)
    for row in rr:
        if row[6] <= 20:
            continue
        c = cams[row[1]]
        gl.append(glint_clearance_mm(c.center[None], np.array([tm[row[2]]]), r, S)[0, 0])
gl = np.array(gl)
print("glint clearance bins (views with solid clearance >= 5 mm):")
for lo, hi in [(-99, 0), (0, 2), (2, 4), (4, 7), (7, 10), (10, 20), (20, 1e9)]:
    m = (gl >= lo) & (gl < hi) & (cl >= 5)
    if m.any():
        print(
            f"  glint {lo:>4}..{hi:<6}: n={m.sum():5d} err RMS {np.sqrt(np.mean(e[m] ** 2)):.4f} p90 {np.percentile(e[m], 90):.4f} share>0.02 {np.mean(e[m] > 0.02):.3f}"
        )
keep = (cl >= 5) & (gl >= 4)
print(
    f"views kept by the hidden test: {keep.sum()} of {len(e)}; centroid error RMS {np.sqrt(np.mean(e[keep] ** 2)):.4f} px, p99 {np.percentile(e[keep], 99):.4f}, share > 0.03 px {np.mean(e[keep] > 0.03):.4f}"
)
for b, name in ((0, "platform"), (1, "leg"), (2, "carriage/rail")):
    m = keep & (res[:, 0] == b)
    print(f"   {name}: n={m.sum()} RMS {np.sqrt(np.mean(e[m] ** 2)):.4f}")
