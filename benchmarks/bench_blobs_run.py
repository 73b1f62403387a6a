"""Blob detection on a run's own renders, through the sensor (the reconstruct
stage's path): the current reconstruction/blobs.py against the one at a git
revision (default: _common.BASELINE_REV), interleaved image by image in one process,
cv2 single-threaded, CPU time per image; the blobs of the two are compared field by
field (bit for bit).

Paths timed per image: detect_blobs on the sensor's simulated pixels
(candidates=, what `reconstruct` does), detect_blobs on the full frame, and
(current code only) detect_blobs_many on the 8 cameras of a frame.  Prints the ms of
CPU per image of each, their ratios and the count of images whose blobs differ.

    .venv/bin/python benchmarks/bench_blobs_run.py RUN [--captures a,b,..] [--frames N]
        [--baseline REV]

RUN: a rendered run (`prs-mocap run` or `prs-mocap render`), e.g. runs/default.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
import tomllib

import cv2
import numpy as np

from prs_mocap.reconstruction.blobs import BlobConfig, detect_blobs, detect_blobs_many
from prs_mocap.reconstruction.exr import read_render
from prs_mocap.reconstruction.sensor import SensorModel, frame_rng

from _common import BASELINE_REV, load_baseline

FIELDS = ("x", "y", "area", "circularity", "peak", "flags", "valid", "flux")
TIMERS = ("old candidates", "new candidates", "old full", "new full", "new many")


def time_capture(run, cap, cams, frames, sensor, cfg, old, ocfg, t):
    """Adds the CPU seconds of each path on one capture's images to t; returns
    (images, images whose blobs differ, blobs)."""
    floor = cfg.frame_floor()
    fr = {}
    for c in cams:
        img = read_render(run, cap, c)
        fr[c] = (
            sensor.simulate(img, frame_rng(0, cap, c), frames, floor=floor),
            sensor.simulated_pixels(img, floor),
        )
    n = bad = nb = 0
    for f in range(frames):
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
    return n, bad, nb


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
    tmp = tempfile.mkdtemp(prefix="bench_blobs_")
    old = load_baseline(a.baseline, tmp, "reconstruction", ("blobs",))["blobs"]
    ocfg = old.BlobConfig(**vars(cfg))
    cams = sorted(os.listdir(os.path.join(a.run, "renders", a.captures.split(",")[0])))
    cams = [c[:-4] for c in cams if c.endswith(".exr")]
    t = dict.fromkeys(TIMERS, 0.0)
    n = bad = nb = 0
    for cap in a.captures.split(","):
        dn, dbad, dnb = time_capture(a.run, cap, cams, a.frames, sensor, cfg, old, ocfg, t)
        n, bad, nb = n + dn, bad + dbad, nb + dnb
    print(
        f"{n} images of {a.run} ({a.captures}; {a.frames} sensor frames each), {nb / n:.1f} "
        f"blobs per image; images whose blobs differ from {a.baseline}'s: {bad}; load average "
        f"{os.getloadavg()[0]:.1f}"
    )
    for k, v in t.items():
        print(f"  {k:15s} {1e3 * v / n:.3f} ms CPU per image")
    print(
        f"  new / old: candidates {t['new candidates'] / t['old candidates']:.2f}, full frame "
        f"{t['new full'] / t['old full']:.2f}, detect_blobs_many / old full "
        f"{t['new many'] / t['old full']:.2f}"
    )


if __name__ == "__main__":
    main()
