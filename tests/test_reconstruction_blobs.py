"""Sensor model, blob centroids, merged blobs, masks."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from prs_mocap.reconstruction.blobs import SATURATED, SPLIT, BlobConfig, detect_blobs
from prs_mocap.cameras.model import Camera
from prs_mocap.reconstruction.masks import build_mask
from prs_mocap.reconstruction.sensor import SensorModel, frame_rng
from prs_mocap.reconstruction.synthetic import render_markers
from tests.helpers import disc_image

CAM = Camera("c", 659, 493, [[1212, 0, 329], [0, 1212, 246], [0, 0, 1]])


@settings(max_examples=40, deadline=None)
@given(st.floats(20, 600), st.floats(20, 450), st.floats(3.0, 6.0))
def test_centroid_accuracy_noise_free(x, y, r):
    b = detect_blobs(disc_image([(x, y)], r=r))
    assert len(b) == 1
    # anti-aliased disc (8x8 supersampling): centroid within 0.025 px of truth
    # (typically <= 0.012 px; the 1/8 px supersampling grid alone can shift a
    # small disc's edge mass by ~0.02 px, e.g. r = 3.25 at y = 20 + 7/32),
    # below the 0.03 px per-frame noise
    assert abs(b.x[0] - x) < 0.025 and abs(b.y[0] - y) < 0.025
    assert b.circularity[0] > 0.7  # pixelised small discs: ~0.8, gate is 0.6


def test_sensor_noise_gives_paper_like_centroid_scatter():
    img = disc_image([(100.3, 200.7), (400.6, 100.2)])
    s = SensorModel()
    xy = np.array([detect_blobs(f).xy[np.argsort(detect_blobs(f).x)] for f in s.iter_frames(img, frame_rng(1, "cap", "cam"), floor=0.05)])
    sd = xy.std(axis=0)
    # the default sensor is tuned for a per-frame centroid std of 0.02-0.05 px
    assert np.all((sd > 0.015) & (sd < 0.06)), sd
    # and unbiased: 120-frame mean within 4 standard errors (+ 0.005 px render floor)
    assert np.all(np.abs(xy.mean(0) - [[100.3, 200.7], [400.6, 100.2]]) < 5 * sd / np.sqrt(120) + 0.005)


def test_sparse_frames_equal_dense_statistics():
    img = disc_image([(100.3, 200.7)])
    s = SensorModel()
    dense = s.simulate(img, frame_rng(0, "a"), n_frames=3)
    sparse = s.simulate(img, frame_rng(0, "a"), n_frames=3, floor=0.05)
    assert dense.shape == sparse.shape == (3, 493, 659)
    # background of dense frames never reaches the blob threshold
    assert (dense[:, :150, :] >= 0.15).sum() == 0
    assert abs(detect_blobs(dense[0]).x[0] - detect_blobs(sparse[0]).x[0]) < 0.2


def test_sensor_saturation_and_quantisation():
    s = SensorModel(read_noise_e=0.0)
    f = next(s.iter_frames(np.full((4, 4), 10.0, np.float32), frame_rng(0)))
    assert np.all(f == 1.0)
    levels = np.unique(next(s.iter_frames(np.random.default_rng(0).random((50, 50)).astype(np.float32), frame_rng(0))))
    assert np.allclose(levels * s.max_dn, np.round(levels * s.max_dn))


def test_merged_blobs_split_never_averaged():
    # two markers 6 px apart, radius 4.2: overlapping -> one component
    img = disc_image([(200.0, 200.0), (206.0, 200.0)])
    b = detect_blobs(img)
    assert len(b) == 2 and np.all(b.flags & SPLIT)
    xs = np.sort(b.x)
    # split centroids are biased by the overlap but each within 0.6 px of its marker,
    # never the average (203)
    assert abs(xs[0] - 200) < 0.6 and abs(xs[1] - 206) < 0.6


def test_close_but_separate_blobs_are_exact():
    img = disc_image([(200.0, 200.0), (211.0, 201.0)])
    b = detect_blobs(img)
    assert len(b) == 2 and not np.any(b.flags & SPLIT)
    o = np.argsort(b.x)
    assert np.allclose(b.xy[o], [[200, 200], [211, 201]], atol=0.01)


def test_three_way_merge_rejected_and_border_clipped():
    img = disc_image([(300, 300), (305, 300), (310, 300), (1.5, 100)])
    b = detect_blobs(img)
    # the triple merge cannot be split into two round halves; the clipped blob is rejected
    assert np.all(np.abs(b.x - 305) > 1.0) and len(b) <= 2
    assert b.rejected["border"] == 1


def test_saturated_blob_centroided_and_flagged():
    img = disc_image([(150.25, 150.75)], peak=3.0)
    frame = SensorModel(read_noise_e=0).expected(img)
    b = detect_blobs(frame)
    assert len(b) == 1 and b.flags[0] & SATURATED and not b.valid[0]
    # flat core: only the edge carries position information; 0.03 px still
    assert abs(b.x[0] - 150.25) < 0.03 and abs(b.y[0] - 150.75) < 0.03
    b2 = detect_blobs(frame, BlobConfig(saturation_reject=False))
    assert b2.valid[0]


def test_mask_drops_stray_blobs():
    stray = disc_image([(50.0, 60.0)], r=3, peak=1.0)
    m = build_mask([detect_blobs(stray)], dilate_px=3.0)
    later = disc_image([(50.5, 60.2), (300, 300)])
    b = m.apply(detect_blobs(later))
    assert len(b) == 1 and abs(b.x[0] - 300) < 0.01 and b.rejected["masked"] == 1


def test_bad_image_shape():
    with pytest.raises(ValueError, match="expected a \\(H, W\\) image"):
        detect_blobs(np.zeros((3, 4, 5), np.float32))
    assert len(detect_blobs(np.zeros((493, 659), np.float32))) == 0


def test_sparse_shortcuts_are_exact():
    """The fast paths give exactly the plain results: support's float32 bound +
    float64 test against the float64 test of every pixel, simulate against
    iter_frames (same random stream), detect_blobs on the simulated pixels
    (candidates) against the full-image threshold pass."""
    rng = np.random.default_rng(4)
    img = disc_image([(100.3, 200.7), (104.9, 203.1), (400.6, 100.2), (300.2, 300.9)])
    img += (rng.random(img.shape) < 0.01) * rng.random(img.shape).astype(np.float32) * 0.05   # faint strays
    for s in (SensorModel(), SensorModel(dark_e=3.0, read_noise_e=0.5), SensorModel(dark_e=12.0)):
        floor_e = 0.05 * s.max_dn / s.dn_per_e
        assert np.array_equal(s.support(img, 0.05), s._support_exact(img.ravel(), floor_e, 4.0))
    s = SensorModel()
    pix = s.simulated_pixels(img, 0.05)
    frames = s.simulate(img, frame_rng(2, "cap", "cam"), n_frames=20, floor=0.05)
    for k, f in enumerate(s.iter_frames(img, frame_rng(2, "cap", "cam"), n_frames=20, floor=0.05)):
        assert np.array_equal(frames[k], f)
        a, b = detect_blobs(f), detect_blobs(f, candidates=pix)
        assert len(a) >= 3 and all(np.array_equal(getattr(a, n), getattr(b, n))
                                   for n in ("x", "y", "area", "flux", "flags", "valid"))
        assert a.rejected == b.rejected


def _random_disc_frames(rng, n_frames):
    """Rendered discs (px) with many close and overlapping pairs, some at the
    image border, raw and through the sensor (noisy sparse, noise-free dense)."""
    cam = Camera("c", 659, 493, [[1000, 0, 0], [0, 1000, 0], [0, 0, 1]])
    noisy, clean = SensorModel(), SensorModel(noise=False)
    for t in range(n_frames):
        c = rng.uniform([0, 0], [659, 493], (int(rng.integers(5, 30)), 2))
        m = int(rng.integers(0, len(c)))
        c = np.r_[c, c[:m] + rng.normal(0, 1, (m, 2)) * rng.uniform(2, 12)]   # partners 2-12 px away
        img = render_markers(cam, np.zeros((0, 3)),
                             extra_discs=[(x, y, rng.uniform(2.5, 6), rng.uniform(0.3, 1.2)) for x, y in c])
        yield img
        yield noisy.simulate(img, frame_rng(t, "a"), 1, floor=0.05)[0]
        yield clean.simulate(img, frame_rng(t, "b"), 1)[0]


def test_merged_path_equals_the_per_group_reference():
    """detect_blobs resolves all merged groups at once (one stacked-crop
    connectedComponents, the 2-means on the cores only, integer sums by
    bincount); every output equals, bit for bit, the per-group code it replaced
    (tests/blobs_reference.py), on frames with hundreds of split and rejected
    merged groups, for three configurations, with cv2 on 1 and 2 threads."""
    import cv2

    from tests import blobs_reference as ref

    rng = np.random.default_rng(5)
    cfgs = [BlobConfig(), BlobConfig(weight_floor=0.05), BlobConfig(min_area_px=2, max_area_px=60, min_circularity=0.7)]
    split = merged = 0
    threads = cv2.getNumThreads()
    try:
        for i, f in enumerate(_random_disc_frames(rng, 16)):
            cv2.setNumThreads(1 + i % 2)
            for cfg in cfgs:
                a, b = ref.detect_blobs(f, ref.BlobConfig(**vars(cfg))), detect_blobs(f, cfg)
                for n in ("x", "y", "area", "circularity", "peak", "flags", "valid", "flux"):
                    u, v = getattr(a, n), getattr(b, n)
                    assert u.dtype == v.dtype and np.array_equal(u, v), (i, n)
                assert a.rejected == b.rejected
                split += int(np.count_nonzero(a.flags & SPLIT))
                merged += a.rejected["merged"]
    finally:
        cv2.setNumThreads(threads)
    # the frames exercise both outcomes of the merged path (counted, not assumed)
    assert split > 500 and merged > 10, (split, merged)


def test_stacked_crops_keep_opencv_component_order():
    """_components relies on cv2.connectedComponents numbering components by
    their first 2x2 block in raster order (so a crop stacked at an even row
    offset keeps its own numbering); check that contract on random crops."""
    import cv2

    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(3000):
        h, w = rng.integers(3, 30, 2)
        img = (rng.random((h, w)) < rng.uniform(0.05, 0.5)).astype(np.uint8)
        img[[0, -1]] = 0
        img[:, [0, -1]] = 0
        n, lab = cv2.connectedComponents(img, connectivity=8, ltype=cv2.CV_32S)
        ys, xs = np.nonzero(lab)
        first = np.full(n, np.iinfo(np.int64).max)
        np.minimum.at(first, lab[ys, xs], (ys // 2) * 10_000 + xs // 2)
        assert np.all(np.diff(first[1:]) > 0)
        checked += n > 2
    assert checked > 1000


def test_detect_blobs_many_equals_one_by_one():
    """detect_blobs_many (the cameras of a frame in one pass: stacked tile
    images, images laid end to end) gives, bit for bit, detect_blobs of each
    image, also for empty images and images with border, small and merged
    groups."""
    from prs_mocap.reconstruction.blobs import detect_blobs_many

    rng = np.random.default_rng(9)
    frames = list(_random_disc_frames(rng, 8))
    blank = np.zeros_like(frames[0])
    for cfg in (BlobConfig(), BlobConfig(min_area_px=2, max_area_px=60, min_circularity=0.7)):
        for k in range(0, len(frames), 5):
            group = [blank] + frames[k:k + 5] + [blank]
            many = detect_blobs_many(group, cfg)
            assert len(many) == len(group)
            for img, m in zip(group, many):
                one = detect_blobs(img, cfg)
                for n in ("x", "y", "area", "circularity", "peak", "flags", "valid", "flux"):
                    assert np.array_equal(getattr(one, n), getattr(m, n)) and getattr(one, n).dtype == getattr(m, n).dtype
                assert one.rejected == m.rejected
    with pytest.raises(ValueError, match="different shapes"):
        detect_blobs_many([blank, blank[:10]])


def test_dark_radiance_is_where_the_sensor_support_starts():
    """SensorModel.dark_radiance: no pixel below it is ever simulated at that floor, and
    one a little above it is (0.0081 for the default sensor at the 0.05 support floor).
    The render jobs get half of it, capped at the renderer's 0.004 (lab/jobs.py);
    a noise-free sensor simulates every pixel, so nothing is dark."""
    import os
    from prs_mocap.lab.jobs import dark_radiance
    from prs_mocap.rig.scene import load_scene
    from tests.helpers import ROOT
    s = SensorModel()
    floor = BlobConfig().frame_floor()
    d = s.dark_radiance(floor)
    assert 0.0079 < d < 0.0083
    r = np.linspace(0.0, 2 * d, 20001, dtype=np.float32)
    sim = np.zeros(r.size, bool)
    sim[s.support(r, floor)] = True
    assert not sim[r < d].any() and sim[r > d * 1.001].all()
    assert SensorModel(noise=False).dark_radiance(floor) == 0.0 and s.dark_radiance(None) == 0.0
    assert dark_radiance(load_scene(os.path.join(ROOT, "scenes", "vandriel2009.toml"))) == 0.004


def test_link_blobs_first_blob_takes_the_track():
    from prs_mocap.reconstruction.blobs import Blobs
    from prs_mocap.reconstruction.capture import link_blobs

    def frame(xy, flags, area):
        xy = np.array(xy, float).reshape(-1, 2)
        m = len(xy)
        return Blobs(xy[:, 0], xy[:, 1], np.array(area, np.int32), np.ones(m), np.ones(m),
                     np.array(flags, np.uint8), np.ones(m, bool), np.ones(m), {})

    frames = [
        frame([[10, 10], [50, 50]], [0, 1], [20, 30]),
        frame([[10.2, 10], [10.4, 10], [50, 50.1]], [2, 0, 0], [22, 5, 31]),   # a second blob by the first
        frame([], [], []),
        frame([[49.9, 50]], [0], [29]),
    ]
    xy, flags, area = link_blobs(frames, link_px=1.0, min_presence=0.5)
    # tracks in the order they start: (10, 10), (50, 50); the second blob near (10, 10)
    # in frame 1 starts a track of its own, seen once (< half the frames): dropped
    assert xy.shape == (4, 2, 2)
    assert np.array_equal(xy[:, 0], [[10, 10], [10.2, 10], [np.nan, np.nan], [np.nan, np.nan]],
                          equal_nan=True)
    assert np.array_equal(xy[:, 1], [[50, 50], [50, 50.1], [np.nan, np.nan], [49.9, 50]],
                          equal_nan=True)
    assert flags.tolist() == [2, 1]                   # OR over the frames
    assert np.allclose(area, [21.0, 30.0])            # mean over the frames that see it
    empty = link_blobs([frame([], [], [])] * 3, 1.0, 0.5)
    assert empty[0].shape == (3, 0, 2) and empty[1].size == 0 and empty[2].size == 0
