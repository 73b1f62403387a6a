"""Static trials: per-frame points from the reconstruction, their summary into
one observation per marker, and C3D files written and read back."""
import numpy as np
import pytest

from prs_mocap.formats.c3d_trials import read_trial, write_trial
from prs_mocap.reconstruction.trials import Trial, TrialConfig, labelled_frames, load_npz, save_npz, pooled_shape, summarise


def reference_cov(scatters: list[np.ndarray], frames: list[int], ratio: float, floor_mm: float) -> list[np.ndarray]:
    """The covariances of the means with the trial-pooled common shape, written out
    independently of reconstruction/trials.py: P = the mean of the scatters scaled to
    determinant 1, itself scaled to determinant 1; cov = S/n + ratio tr(P^-1 S)/3 P + floor^2 I."""
    P = sum(S / np.linalg.det(S) ** (1 / 3) for S in scatters) / len(scatters)
    P = P / np.linalg.det(P) ** (1 / 3)
    return [S / n + ratio * np.trace(np.linalg.inv(P) @ S) / 3 * P + floor_mm ** 2 * np.eye(3)
            for S, n in zip(scatters, frames)]


def _trial(rng, F=60, n=4, sigma=0.02):
    truth = rng.normal(0, 300, (n, 3))
    X = truth[None] + rng.normal(0, sigma, (F, n, 3))
    return truth, Trial([f"leg1.{j + 1}" for j in range(n)], X, 100.0)


def test_summary_mean_and_covariance_over_the_frames_without_gaps():
    rng = np.random.default_rng(3)
    _, tr = _trial(rng)
    tr.X[5:15, 1] = np.nan          # a gap of 10 frames
    tr.X[:40, 3] = np.nan           # seen in 20 of 60 frames < min_presence 0.5
    cfg = TrialConfig(cov_floor_mm=0.01, common_ratio=0.05, min_frames=10, min_presence=0.5)
    s = summarise(tr, cfg)
    assert sorted(s.markers) == ["leg1.1", "leg1.2", "leg1.3"]
    assert "leg1.4" in s.dropped and "20 of 60" in s.dropped["leg1.4"]
    m = s.markers["leg1.2"]
    seen = np.r_[0:5, 15:60]
    assert m["frames"] == 50
    # the same numbers numpy gives on the 50 frames that see the marker (float64: 1e-9 mm)
    assert np.allclose(m["xyz"], tr.X[seen, 1].mean(0), atol=1e-9)
    # the common part's shape pooled over the three markers kept (leg1.4 is not in the pool)
    frames = [tr.X[:, j][np.isfinite(tr.X[:, j, 0])] for j in range(3)]
    ref = reference_cov([np.cov(f.T, ddof=1) for f in frames], [len(f) for f in frames], 0.05, 0.01)
    for j in range(3):
        assert np.allclose(s.markers[f"leg1.{j + 1}"]["cov"], ref[j], rtol=1e-9, atol=1e-15)
    assert m["n_views"] is None and m["rms_px"] is None
    # "own": each marker's own scatter shape, S (1/n + ratio) + floor^2 I
    own = summarise(tr, TrialConfig(cov_floor_mm=0.01, common_ratio=0.05, common_shape="own")).markers["leg1.2"]
    cov = np.cov(tr.X[seen, 1].T, ddof=1) * (1 / 50 + 0.05) + 0.01 ** 2 * np.eye(3)
    assert np.allclose(own["cov"], cov, rtol=1e-9, atol=1e-15)
    assert own["xyz"] == m["xyz"]


def test_pooled_common_shape_is_nearer_the_shared_shape_than_each_markers_own():
    """Markers that share a camera geometry share their scatter's shape (here a depth
    direction 3x the lateral sigma, turned), each at its own scale: the trial's pooled shape
    is the mean of 12 markers' shapes, so its error is ~1/sqrt(12) = 0.29 of one marker's.
    Over 50 trials of 40 frames the pool's mean Frobenius error must be below a third of
    the markers' own (0.29 expected and measured; with no pooling the ratio would be 1)."""
    rng = np.random.default_rng(21)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    shape = Q @ np.diag([1.0, 1.0, 9.0]) @ Q.T
    shape /= np.linalg.det(shape) ** (1 / 3)
    L = np.linalg.cholesky(shape)
    own_err, pool_err = [], []
    for _ in range(50):
        scale = rng.uniform(0.01, 0.04, 12)                       # mm: markers differ in noise level
        X = rng.normal(size=(40, 12, 3)) @ L.T * scale[None, :, None] + rng.normal(0, 300, (12, 3))
        tr = Trial([f"leg1.{j + 1:02d}" for j in range(12)], X, 100.0)
        S = np.array([np.cov(X[:, j].T) for j in range(12)])
        own = S / np.cbrt(np.linalg.det(S))[:, None, None]
        own_err.append(np.linalg.norm(own - shape, axis=(1, 2)).mean())
        P = pooled_shape(S)
        pool_err.append(np.linalg.norm(P - shape))
        # summarise uses that pool: each marker's common part is its own scale in P times P
        m = summarise(tr, TrialConfig(common_ratio=1.0)).markers["leg1.05"]
        ref = reference_cov(list(S), [40] * 12, 1.0, 0.0)[4]
        assert np.allclose(m["cov"], ref, rtol=1e-9)
    assert np.mean(pool_err) < np.mean(own_err) / 3


def test_common_shape_edge_cases():
    rng = np.random.default_rng(5)
    _, tr = _trial(rng, F=30, n=3)
    # one marker: the pool is its own shape, the same numbers as "own"
    one = Trial(tr.labels[:1], tr.X[:, :1], 100.0)
    a = summarise(one, TrialConfig()).markers["leg1.1"]["cov"]
    b = summarise(one, TrialConfig(common_shape="own")).markers["leg1.1"]["cov"]
    assert np.allclose(a, b, rtol=1e-12)
    # a marker whose frames are all the same point (a scatter of rank 0) stays out of the
    # pool and gets no common part (its scale in the pool's shape is 0), not NaN
    tr.X[:, 2] = tr.X[0, 2]
    s = summarise(tr, TrialConfig(cov_floor_mm=0.001))
    assert np.allclose(s.markers["leg1.3"]["cov"], 0.001 ** 2 * np.eye(3), rtol=1e-9)
    assert all(np.isfinite(m["cov"]).all() for m in s.markers.values())
    with pytest.raises(ValueError, match="common shape"):
        TrialConfig(common_shape="body")


def test_summary_covariance_is_honest_for_independent_frames():
    # the frame scatter / n is the covariance of the mean: the mean's error
    # normalised by it is Hotelling's T^2 (3 dof, 30 frames), of expectation
    # 3 * 29 / 25 = 3.48; over 400 trials its mean has sd ~0.16, so
    # 3.48 +- 0.55 is a 3.4-sigma band (and excludes 1/n-less or n^2 scalings)
    rng = np.random.default_rng(8)
    chi2 = []
    for _ in range(400):
        truth, tr = _trial(rng, F=30, n=1, sigma=0.05)
        m = summarise(tr, TrialConfig(cov_floor_mm=0.0, common_ratio=0.0)).markers["leg1.1"]
        e = np.asarray(m["xyz"]) - truth[0]
        chi2.append(e @ np.linalg.solve(np.asarray(m["cov"]), e))
    assert 2.93 < np.mean(chi2) < 4.03


def test_too_few_frames_and_bad_settings_refused():
    rng = np.random.default_rng(1)
    _, tr = _trial(rng, F=5)
    with pytest.raises(ValueError, match="5 frames, fewer than the 10"):
        summarise(tr, TrialConfig(min_frames=10))
    with pytest.raises(ValueError, match="cov floor"):
        TrialConfig(cov_floor_mm=-1)
    with pytest.raises(ValueError, match="common ratio"):
        TrialConfig(common_ratio=float("nan"))
    with pytest.raises(ValueError, match="min frames"):
        TrialConfig(min_frames=1)


def test_c3d_write_read_round_trip_with_gaps_and_prefix(tmp_path):
    rng = np.random.default_rng(2)
    _, tr = _trial(rng, F=20, n=3)
    tr.X[3, 0] = np.nan
    tr.X[7:9, 2] = np.nan
    write_trial(tmp_path / "t.c3d", tr, subject="PRS", capture="phase1.1")
    ct = read_trial(tmp_path / "t.c3d")
    assert ct.raw_labels == ["PRS:leg1.1", "PRS:leg1.2", "PRS:leg1.3"] and ct.units == "mm"
    assert ct.trial.rate_hz == 100.0 and ct.trial.frames == 20 and ct.gaps == 3
    gap = np.isnan(tr.X[..., 0])
    assert (np.isnan(ct.trial.X[..., 0]) == gap).all()
    # C3D stores float32: |x| < 1000 mm -> 6e-5 mm resolution
    assert np.abs(ct.trial.X[~gap] - tr.X[~gap]).max() < 1e-4
    assert not list(tmp_path.glob(".*"))          # no temporary file left


def test_read_trial_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.c3d: trial not found"):
        read_trial(tmp_path / "nope.c3d")
    bad = tmp_path / "bad.c3d"
    bad.write_bytes(b"not a c3d file at all" * 40)
    with pytest.raises(ValueError, match="bad.c3d: not a readable C3D file"):
        read_trial(bad)


def test_labelled_frames_of_a_reconstructed_capture(tmp_path):
    """The per-frame points kept for the trial export average to the capture's own means, label by label."""
    from prs_mocap.reconstruction.capture import reconstruct_capture
    from prs_mocap.reconstruction.sensor import SensorModel
    from prs_mocap.reconstruction.synthetic import camera_ring, random_markers, render_markers

    cams = camera_ring()
    rng = np.random.default_rng(10)
    X = random_markers(rng, 6, min_sep_mm=80)
    imgs = {c.name: render_markers(c, X) for c in cams}
    templates = {"body": {f"body.{j + 1}": X[j] for j in range(4)}}
    priors = {f"body.{j + 1}": X[j] for j in range(4)}
    res = reconstruct_capture(imgs, cams, SensorModel(frames=30, rate_hz=50.0), templates=templates, priors=priors,
                              seed=3, capture="t")
    assert sorted(res.markers) == ["body.1", "body.2", "body.3", "body.4"]
    tr = labelled_frames(res, 50.0)
    save_npz(tmp_path / "t.npz", tr)
    back = load_npz(tmp_path / "t.npz")
    assert back.labels == tr.labels and back.rate_hz == 50.0 and back.X.shape == (30, 4, 3)
    for j, lab in enumerate(back.labels):
        assert np.allclose(np.nanmean(back.X[:, j], axis=0), res.markers[lab]["xyz"], atol=1e-9)
        # and each label's frames are that marker's (per-frame scatter ~0.03 mm)
        assert np.abs(back.X[:, j] - X[int(lab[-1]) - 1]).max() < 0.5
