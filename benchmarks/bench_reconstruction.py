"""Throughput of the reconstruction: eight 659x493 images -> labelled 3D points,
in multi-camera frames per second, with the time per stage.

Run: .venv/bin/python benchmarks/bench_reconstruction.py [n_frames]
"""
import sys
import time

import numpy as np

from reconstruction.blobs import detect_blobs
from reconstruction.correspondence import _gather, match_views
from reconstruction.labelling import label_points
from reconstruction.sensor import SensorModel, frame_rng
from reconstruction.synthetic import camera_ring, random_markers, render_markers
from reconstruction.triangulation import refine_points


def main(n=20):
    cams = camera_ring()
    rng = np.random.default_rng(0)
    X = random_markers(rng, 30)
    templates = {f"b{i}": {f"b{i}.{j}": X[3 * i + j] for j in range(3)} for i in range(10)}
    priors = {l: p for t in templates.values() for l, p in t.items()}
    sensor = SensorModel()
    t0 = time.perf_counter()
    frames = {c.name: sensor.simulate(render_markers(c, X), frame_rng(0, "bench", c.name), n, floor=0.05) for c in cams}
    t_sim = (time.perf_counter() - t0) / n
    st = {"blobs": 0.0, "undistort": 0.0, "correspondence": 0.0, "triangulation": 0.0, "labelling": 0.0}
    npts = []
    for f in range(n):
        t = time.perf_counter()
        bl = [detect_blobs(frames[c.name][f]) for c in cams]
        st["blobs"] += time.perf_counter() - t
        t = time.perf_counter()
        pts = [c.undistort_points(b.xy) for c, b in zip(cams, bl)]
        st["undistort"] += time.perf_counter() - t
        t = time.perf_counter()
        T, _ = match_views(cams, pts)
        st["correspondence"] += time.perf_counter() - t
        t = time.perf_counter()
        tri = refine_points(cams, _gather(pts, T), sigma=0.03, iterations=4)
        st["triangulation"] += time.perf_counter() - t
        t = time.perf_counter()
        res = label_points(tri.X, templates, priors)
        st["labelling"] += time.perf_counter() - t
        npts.append(len(res.labels))
    total = sum(st.values())
    print(f"frames: {n}, markers: 30, cameras: 8 (659x493)")
    print(f"throughput (per-frame full pipeline): {n / total:.1f} multi-camera frames/s")
    for k, v in st.items():
        print(f"  {k:15s} {1e3 * v / n:8.2f} ms/frame  ({100 * v / total:4.1f} %)")
    print(f"  per image blob detection: {1e3 * st['blobs'] / n / 8:.3f} ms")
    print(f"labelled points per frame: {np.mean(npts):.1f} / 30")
    print(f"(sensor simulation, not part of the camera pipeline: {1e3 * t_sim:.1f} ms per 8-camera frame)")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 20)
