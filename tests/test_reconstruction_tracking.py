"""MarkerTracker: labelled markers of a moving stream, frame to frame.

The tracker must give what the unlabelled path (match_points -> refine_points ->
label_points) gives on the same frames, fall back to it when a marker is lost
or a gate refuses, and never take a stray blob or another marker's blob as a
view. Streams are rigid bodies swaying at 200 Hz (synthetic.moving_bodies);
blobs are the projections with 0.03 px Gaussian noise (the rendered centroid
scatter), or, in the last test, detected in rendered sensor frames."""
from __future__ import annotations

import numpy as np
import pytest

from prs_mocap.reconstruction.blobs import detect_blobs_many
from prs_mocap.reconstruction.sensor import SensorModel, frame_rng
from prs_mocap.reconstruction.synthetic import camera_ring, moving_bodies, random_markers, render_markers
from prs_mocap.reconstruction.tracking import MarkerTracker, TrackConfig, unlabelled_frame

CAMS = camera_ring()
NOISE_PX = 0.03


def bodies(seed: int, n: int = 8):
    """Rest pose of n compact 3-marker bodies, templates, and the stream's body index lists."""
    rng = np.random.default_rng(seed)
    centres = random_markers(rng, n, min_sep_mm=160.0)
    X = np.concatenate([c + random_markers(rng, 3, half_extent=(50.0,) * 3, center=(0.0, 0.0, 0.0), min_sep_mm=35.0)
                        for c in centres])
    templates = {f"b{i}": {f"b{i}.{j}": X[3 * i + j] for j in range(3)} for i in range(n)}
    return rng, X, templates, [np.arange(3 * i, 3 * i + 3) for i in range(n)]


def labels_of(n: int) -> list[str]:
    return [f"b{i}.{j}" for i in range(n) for j in range(3)]


def projected(rng, X):
    """Ideal blob centroids per camera: the projections plus centroid noise, shuffled."""
    out = []
    for c in CAMS:
        uv = c.project(X) + rng.normal(0.0, NOISE_PX, (len(X), 2))
        out.append(uv[rng.permutation(len(uv))])
    return out


def unlabelled(pts, templates, priors):
    return unlabelled_frame(CAMS, pts, templates, priors, sigma_px=NOISE_PX)[0]


@pytest.mark.parametrize("seed", [3, 17])
def test_tracked_frames_equal_the_unlabelled_path(seed):
    """Same labels every frame and, with the same views, the same points: both end
    in one Gauss-Newton refinement of the same pixels, which stops at a step
    < 1e-7 mm, so 1e-5 mm is far above their difference and far below the 0.02 mm
    a point moves with its centroid noise. Only the first frame is unlabelled."""
    rng, X, templates, idx = bodies(seed)
    path = moving_bodies(rng, X, idx, 30)
    labels = labels_of(len(idx))
    priors = dict(zip(labels, path[0]))
    tr = MarkerTracker(CAMS, templates, priors, track=TrackConfig(sigma_px=NOISE_PX))
    last = dict(priors)
    for f in range(len(path)):
        pts = projected(rng, path[f])
        out = tr.frame(pts)
        ref = unlabelled(pts, templates, last)
        last.update(ref)
        assert out.tracked == (f > 0), f"frame {f}"
        assert sorted(out.labels) == sorted(ref) == sorted(labels), f"frame {f}"
        d = max(float(np.abs(out.labels[lb] - ref[lb]).max()) for lb in labels)
        assert d < 1e-5, f"frame {f}: tracked and unlabelled points differ by {d:.2e} mm"
        err = max(float(np.linalg.norm(out.labels[lb] - path[f][k])) for k, lb in enumerate(labels))
        assert err < 0.2, f"frame {f}: {err:.3f} mm from the truth"   # ~10 sigma of a 0.02 mm point
    assert tr.booted == 1


def test_lost_marker_falls_back_and_tracking_resumes():
    """A marker seen by one camera only for two frames: those frames go through the
    unlabelled path, which labels the rest (the body keeps its two other markers
    through the priors); when the marker is back, it is labelled and the next frame is
    tracked again."""
    rng, X, templates, idx = bodies(5)
    path = moving_bodies(rng, X, idx, 12)
    labels = labels_of(len(idx))
    tr = MarkerTracker(CAMS, templates, dict(zip(labels, path[0])), track=TrackConfig(sigma_px=NOISE_PX))
    lost = labels.index("b2.1")
    seen = []
    for f in range(len(path)):
        pts = projected(rng, path[f])
        if f in (4, 5):      # hidden in every camera but the first
            pts = [p if c == 0 else np.delete(p, np.flatnonzero(
                np.linalg.norm(p - CAMS[c].project(path[f][lost][None]), axis=1) < 0.5), axis=0)
                   for c, p in enumerate(pts)]
        out = tr.frame(pts)
        seen.append((out.tracked, "b2.1" in out.labels, len(out.labels)))
    assert seen[3] == (True, True, 24)
    assert seen[4] == (False, False, 23) and seen[5] == (False, False, 23)
    assert seen[6] == (False, True, 24)             # back: unlabelled path, all labelled
    assert all(s == (True, True, 24) for s in seen[7:])
    assert tr.booted == 4


def test_stray_blobs_beside_markers_are_not_taken():
    """A stray reflection 1.5 px from a marker in three cameras, inside the 3 px
    gate: the prediction (0.05 mm off once the velocity is known) is nearest to the
    marker's own blob, so the marker keeps its eight views and its point stays
    within its noise (~0.02 mm; a stray taken in three views would move it ~0.3 mm)."""
    rng, X, templates, idx = bodies(7)
    path = moving_bodies(rng, X, idx, 6)
    labels = labels_of(len(idx))
    tr = MarkerTracker(CAMS, templates, dict(zip(labels, path[0])), track=TrackConfig(sigma_px=NOISE_PX))
    k = labels.index("b4.0")
    for f in range(len(path)):
        pts = projected(rng, path[f])
        if f >= 2:
            for c in (1, 3, 6):
                pts[c] = np.vstack([pts[c], CAMS[c].project(path[f][k][None]) + [1.5, 0.0]])
        out = tr.frame(pts)
        assert out.tracked == (f > 0) and sorted(out.labels) == sorted(labels)
        err = np.linalg.norm(out.labels["b4.0"] - path[f][k])
        assert err < 0.1, f"frame {f}: b4.0 {err:.3f} mm from the truth"     # 5 sigma
    assert tr.booted == 1


def test_stream_jump_is_refused_not_mislabelled():
    """The bodies jump 30 mm between two frames (a dropped stretch of the stream):
    the predictions find no blob in their gates, so the frame goes through the
    unlabelled path and every label is still right. So does the next one: its
    velocity spans the jump. Then tracking resumes."""
    rng, X, templates, idx = bodies(9)
    path = moving_bodies(rng, X, idx, 8)
    path[5:] += np.array([30.0, -20.0, 10.0])
    labels = labels_of(len(idx))
    tr = MarkerTracker(CAMS, templates, dict(zip(labels, path[0])), track=TrackConfig(sigma_px=NOISE_PX))
    for f in range(len(path)):
        out = tr.frame(projected(rng, path[f]))
        assert out.tracked == (f not in (0, 5, 6)), f"frame {f}"
        err = max(float(np.linalg.norm(out.labels[lb] - path[f][i])) for i, lb in enumerate(labels))
        assert err < 0.2, f"frame {f}: a label {err:.3f} mm from its marker"


def test_rendered_stream_tracks_through_the_blob_detector():
    """Rendered sensor frames of a moving stream through detect_blobs_many: the
    tracker labels what the unlabelled path labels in every frame, takes at most two
    frames through it (the first, and one where merged blobs refuse a gate), and its
    points are no further from the truth than the unlabelled path's (RMS; the tracker
    leaves merged blobs out, the unlabelled path may keep them: measured 0.115 against
    0.131 mm over the bench's 200 frames)."""
    rng, X, templates, idx = bodies(1, n=10)
    path = moving_bodies(rng, X, idx, 12)
    labels = labels_of(len(idx))
    sensor = SensorModel()
    tr = MarkerTracker(CAMS, templates, dict(zip(labels, path[0])))
    last = dict(zip(labels, path[0]))
    e_t, e_u = [], []
    for f in range(len(path)):
        images = [sensor.simulate(render_markers(c, path[f]), frame_rng(f, "track", c.name), 1, floor=0.05)[0]
                  for c in CAMS]
        pts = [c.undistort_points(b.xy) for c, b in zip(CAMS, detect_blobs_many(images))]
        out = tr.frame(pts)
        ref, _ = unlabelled_frame(CAMS, pts, templates, last)
        last.update(ref)
        assert sorted(out.labels) == sorted(ref), f"frame {f}"
        e_t += [np.linalg.norm(out.labels[lb] - path[f][i]) for i, lb in enumerate(labels) if lb in out.labels]
        e_u += [np.linalg.norm(ref[lb] - path[f][i]) for i, lb in enumerate(labels) if lb in ref]
    assert tr.booted <= 2
    rms_t, rms_u = np.sqrt(np.mean(np.square(e_t))), np.sqrt(np.mean(np.square(e_u)))
    assert rms_t <= rms_u * 1.05, (rms_t, rms_u)


def test_bad_input_is_named():
    rng, X, templates, idx = bodies(3)
    tr = MarkerTracker(CAMS, templates)
    with pytest.raises(ValueError, match="7 blob lists for 8 cameras"):
        tr.frame(projected(rng, X)[:7])
    with pytest.raises(ValueError, match="gate_px"):
        TrackConfig(gate_px=0.0)
