"""Diagnostic (evaluation only): per-view centroid error of each marker on the
noise-free expected sensor image against the true projection, and whether the
leg body or another body is near the marker's line of sight.

    python benchmarks/diag_views.py RUN "" VIEWS.json     ("" = every capture)
"""

import json, sys
from pathlib import Path
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from prs_mocap.reconstruction.blobs import BlobConfig, detect_blobs
from prs_mocap.cameras.model import load_cameras
from prs_mocap.reconstruction.exr import read_render
from prs_mocap.reconstruction.sensor import SensorModel
from prs_mocap.rig.design import load_run_design
import dataclasses

run = Path(sys.argv[1])
caps = sys.argv[2].split(",") if len(sys.argv) > 2 and sys.argv[2] else None
design = load_run_design(run)
sensor = SensorModel(**dataclasses.asdict(design.scene.sensor))
bcfg = BlobConfig(**dataclasses.asdict(design.scene.blobs))
cams = load_cameras(run / "truth" / "cameras.json")
rows = []
for c in design.captures:
    if caps and c.id not in caps:
        continue
    truth = json.loads((run / "truth" / "markers" / f"{c.id}.json").read_text())["markers"]
    labs = sorted(truth)
    X = np.array([truth[l] for l in labs])
    for cam in cams:
        img = read_render(run, c.id, cam.name)
        b = detect_blobs(sensor.expected(img).astype(np.float32), bcfg)
        uv = cam.project(X)
        for k, lab in enumerate(labs):
            d = (
                np.hypot(b.xy[:, 0] - uv[k, 0], b.xy[:, 1] - uv[k, 1])
                if len(b)
                else np.array([99.0])
            )
            i = int(np.argmin(d))
            if d[i] > 1.5:
                continue
            others = np.hypot(uv[:, 0] - uv[k, 0], uv[:, 1] - uv[k, 1])
            others[k] = 99
            rows.append(
                (
                    c.id,
                    cam.name,
                    lab,
                    float(b.xy[i, 0] - uv[k, 0]),
                    float(b.xy[i, 1] - uv[k, 1]),
                    float(b.flux[i]) if hasattr(b, "flux") else 0.0,
                    float(others.min()),
                )
            )
json.dump(rows, open(sys.argv[3] if len(sys.argv) > 3 else "/tmp/diag_views.json", "w"))
err = np.array([np.hypot(r[3], r[4]) for r in rows])
iso = np.array([r[6] > 20 for r in rows])
print(
    f"{len(rows)} views; isolated {iso.sum()}: RMS {np.sqrt(np.mean(err[iso] ** 2)):.4f} px; "
    f"share > 0.03 px: {np.mean(err[iso] > 0.03):.3f}"
)
for body in ("platform", "leg", "carriage", "rail"):
    m = iso & np.array([r[2].startswith(body) for r in rows])
    if m.any():
        print(
            f"  {body:9s} n={m.sum():4d} RMS {np.sqrt(np.mean(err[m] ** 2)):.4f} px  p95 {np.percentile(err[m], 95):.4f}  max {err[m].max():.3f}"
        )
