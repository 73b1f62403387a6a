"""Blob detection on a run's own renders, through the sensor (the reconstruct
stage's path): the current reconstruction/blobs.py against the one at a git
revision (default: bench_reconstruction.BASELINE_REV), interleaved image by
image in one process, cv2 single-threaded, CPU time per image; the blobs of the
two are compared field by field (bit for bit).

Paths timed per image: detect_blobs on the sensor's simulated pixels
(candidates=, what `reconstruct` does), detect_blobs on the full frame, and
(current code only) detect_blobs_many on the 8 cameras of a frame.

Run: .venv/bin/python benchmarks/bench_blobs_run.py RUN [--captures a,b,..] [--frames N] [--baseline REV]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import tomllib

import cv2
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from bench_reconstruction import BASELINE_REV, load_baseline  # noqa: E402
from prs_mocap.reconstruction.blobs import BlobConfig, detect_blobs, detect_blobs_many  # noqa: E402
from prs_mocap.reconstruction.exr import read_render  # noqa: E402
from prs_mocap.reconstruction.sensor import SensorModel, frame_rng  # noqa: E402

FIELDS = ("x", "y", "area", "circularity", "peak", "flags", "valid", "flux")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run")
    ap.add_argument("--captures", default="phase1.1,phase2.2.3,validation.3,mask")
    ap.add_argument("--frames", type=int, default=10, help="sensor frames per capture and camera")
    ap.add_argument("--baseline", default=BASELINE_REV)
    a = ap.parse_args(argv)
    cv2.setNumThreads(1)
    with open(os.path.join(a.run, "scene.toml"), "rb") as fh:
        sc = tomllib.load(fh)
    sensor = SensorModel.from_dict(sc.get("sensor"))
    cfg = BlobConfig.from_dict(sc.get("blobs"))
    old = load_baseline(a.baseline, tempfile.mkdtemp(prefix="bench_blobs_"))["blobs"]
    ocfg = old.BlobConfig(**vars(cfg))
    floor = cfg.frame_floor()
    cams = sorted(os.listdir(os.path.join(a.run, "renders", a.captures.split(",")[0])))
    cams = [c[:-4] for c in cams if c.endswith(".exr")]
    t = dict.fromkeys(("old candidates", "new candidates", "old full", "new full", "new many"), 0.0)
    n = bad = nb = 0
    for cap in a.captures.split(","):
        fr = {}
        for c in cams:
            img = read_render(a.run, cap, c)
            fr[c] = (
                sensor.simulate(img, frame_rng(0, cap, c), a.frames, floor=floor),
                sensor.simulated_pixels(img, floor),
            )
        for f in range(a.frames):
            for c in cams:
                im, pix = fr[c][0][f], fr[c][1]
                for key, fn in (
                    ("old candidates", lambda: old.detect_blobs(im, ocfg, candidates=pix)),
                    ("new candidates", lambda: detect_blobs(im, cfg, candidates=pix)),
                    ("old full", lambda: old.detect_blobs(im, ocfg)),
                    ("new full", lambda: detect_blobs(im, cfg)),
                ):
                    c0 = time.process_time()
                    r = fn()
                    t[key] += time.process_time() - c0
                    if key == "old candidates":
                        ref = r
                    elif key == "new candidates":
                        bad += not (
                            all(np.array_equal(getattr(ref, k), getattr(r, k)) for k in FIELDS)
                            and ref.rejected == r.rejected
                        )
                n += 1
                nb += len(ref)
            c0 = time.process_time()
            detect_blobs_many([fr[c][0][f] for c in cams], cfg)
            t["new many"] += time.process_time() - c0
    print(
        f"{n} images of {a.run} ({a.captures}; {a.frames} sensor frames each), {nb / n:.1f} blobs per image; "
        f"images whose blobs differ from {a.baseline}'s: {bad}; load average {os.getloadavg()[0]:.1f}"
    )
    for k, v in t.items():
        print(f"  {k:15s} {1e3 * v / n:.3f} ms CPU per image")
    print(
        f"  new / old: candidates {t['new candidates'] / t['old candidates']:.2f}, full frame "
        f"{t['new full'] / t['old full']:.2f}, detect_blobs_many / old full {t['new many'] / t['old full']:.2f}"
    )


if __name__ == "__main__":
    main()
