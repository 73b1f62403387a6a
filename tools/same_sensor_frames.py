"""Behaviour check for render changes that should not change what the sensor sees: do
two run folders' renders give the same sensor frames and blobs?

    .venv/bin/python tools/same_sensor_frames.py REF_RUN NEW_RUN

For every image below REF_RUN/renders that NEW_RUN also has: the pixels that differ
(and the largest value any of them has in either image), the simulated pixel sets at
the default blob floor (SensorModel.support), one noisy sensor frame of each (the same
seed) and its blobs. A render change that only moves pixels under the sensor's support
(blender/job.py dark_radiance) gives 0 in the last two counts. Exit status 1 when any
image has another simulated set, other frames or other blobs.
"""

from __future__ import annotations

import os
import sys

import numpy as np

from prs_mocap.reconstruction.blobs import BlobConfig, detect_blobs
from prs_mocap.reconstruction.exr import read_exr
from prs_mocap.reconstruction.sensor import SensorModel, frame_rng


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print(__doc__)
        return 2
    a, b = argv
    s, bc = SensorModel(), BlobConfig()
    floor = bc.frame_floor()
    n = n_pix = n_sim = n_frames = 0
    largest = 0.0
    for cap in sorted(os.listdir(os.path.join(a, "renders"))):
        for fn in sorted(os.listdir(os.path.join(a, "renders", cap))):
            pb = os.path.join(b, "renders", cap, fn)
            if not fn.endswith(".exr") or not os.path.exists(pb):
                continue
            x, y = read_exr(os.path.join(a, "renders", cap, fn)), read_exr(pb)
            n += 1
            changed = x != y
            if changed.any():
                n_pix += 1
                largest = max(
                    largest, float(np.abs(x[changed]).max()), float(np.abs(y[changed]).max())
                )
            px, py = s.simulated_pixels(x, floor), s.simulated_pixels(y, floor)
            if not np.array_equal(px, py):
                n_sim += 1
                continue
            fx = next(s.iter_frames(x, frame_rng(1, cap, fn), n_frames=1, floor=floor, pixels=px))
            fy = next(s.iter_frames(y, frame_rng(1, cap, fn), n_frames=1, floor=floor, pixels=py))
            bx, by = detect_blobs(fx, bc, candidates=px), detect_blobs(fy, bc, candidates=py)
            if not (np.array_equal(fx, fy) and np.array_equal(bx.xy, by.xy)):
                n_frames += 1
    print(
        f"{n} images: {n_pix} with changed pixels (largest value of a changed pixel "
        f"{largest:.5f}), {n_sim} with another simulated pixel set, "
        f"{n_frames} with other sensor frames or blobs"
    )
    return 1 if n_sim or n_frames else 0


if __name__ == "__main__":
    sys.exit(main())
