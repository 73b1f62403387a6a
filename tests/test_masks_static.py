"""Masks of the camera-calibration session (reconstruction/masks.static_mask): blobs
that stay put through the wand wave are stray light and are masked; the wand's
own blobs, which move, are not."""
from __future__ import annotations

import numpy as np

from prs_mocap.reconstruction.blobs import Blobs
from prs_mocap.reconstruction.masks import static_mask


def blobs(xy, area=20):
    xy = np.asarray(xy, float).reshape(-1, 2)
    n = len(xy)
    return Blobs(xy[:, 0], xy[:, 1], np.full(n, area, np.int32), np.ones(n), np.ones(n), np.zeros(n, np.uint8),
                 np.ones(n, bool), np.ones(n))


def test_static_blob_masked_moving_wand_kept():
    rng = np.random.default_rng(0)
    strobe = np.array([320.0, 240.0])           # another camera's strobe ring: in view all along
    frames, wand = [], []
    for f in range(200):
        w = rng.uniform([10, 10], [649, 483], (2, 2))        # the two wand markers, somewhere new each frame
        wand.append(w)
        pts = list(w)
        if f % 10 != 0:                                      # hidden behind the wand in 10 % of the frames
            pts.append(strobe + rng.normal(0, 0.05, 2))      # centroid noise of a sensor frame
        frames.append(blobs(pts))
    frames[5] = None                                         # a frame without an image does not count
    m = static_mask(frames)
    assert len(m.radii) == 1
    assert np.linalg.norm(m.centers[0] - strobe) < 0.05
    assert 3.0 + np.sqrt(20 / np.pi) - 1e-9 <= m.radii[0] < 6.0   # blob radius + 3 px dilation
    w = np.concatenate(wand)
    inside = m.contains(w)
    # only wand blobs that happen to pass over the strobe (a disc of ~5.5 px) are masked
    assert inside.sum() <= 1 and not np.any(np.linalg.norm(w[~inside] - strobe, axis=1) < 5.0)


def test_nothing_static_nothing_masked():
    rng = np.random.default_rng(1)
    frames = [blobs(rng.uniform([0, 0], [659, 493], (2, 2))) for _ in range(100)]
    assert len(static_mask(frames).radii) == 0
    assert len(static_mask([None, blobs(np.zeros((0, 2)))]).radii) == 0
