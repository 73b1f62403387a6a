"""Correspondence without labels, ghosts, DLT + refinement, covariance honesty,
labelling and the capture entry point."""
import numpy as np
from hypothesis import given, settings, strategies as st

from prs_mocap.cameras.model import CameraGroup
from prs_mocap.reconstruction.correspondence import match_views
from prs_mocap.reconstruction.labelling import label_points
from prs_mocap.reconstruction.synthetic import camera_ring, random_markers, render_markers
from prs_mocap.reconstruction.triangulation import refine_points, triangulate_dlt

CAMS = camera_ring()  # 8 cams, r = 2 m, h 1.2/1.8 m, fx = 1212 px, aimed at (0,0,150)


def project_ideal(cams, X):
    """Ideal pixels (C, N, 2) of points X (N, 3) mm in every camera."""
    return CameraGroup(cams).project(X, distort=False)


def shuffled_views(X, sigma, rng, drop=()):
    uv = project_ideal(CAMS, X) + rng.normal(0, sigma, (8, len(X), 2))
    perms, pts = [], []
    for c in range(8):
        keep = np.array([i for i in range(len(X)) if (c, i) not in drop], int)
        p = rng.permutation(keep)
        perms.append(p)
        pts.append(uv[c, p])
    return pts, perms


def test_unlabelled_correspondence_30_markers_8_cams():
    rng = np.random.default_rng(5)
    n_pure = n_tracks = 0
    for trial in range(5):
        X = random_markers(rng, 30)
        pts, perms = shuffled_views(X, 0.05, rng)
        T, w = match_views(CAMS, pts)
        n_tracks += len(T)
        for row in T:
            ids = {perms[c][b] for c, b in enumerate(row) if b >= 0}
            n_pure += len(ids) == 1
    # every marker found, no mixed (ghost) track, over 150 markers
    assert n_tracks == 150 and n_pure == 150


def test_ghost_rejection_two_view_ambiguity_and_single_view():
    rng = np.random.default_rng(6)
    X = random_markers(rng, 30)
    # marker 0 seen only by cams 0 and 1, marker 1 only by cam 2
    drop = {(c, 0) for c in range(2, 8)} | {(c, 1) for c in range(8) if c != 2}
    pts, perms = shuffled_views(X, 0.05, rng, drop)
    T, _ = match_views(CAMS, pts)
    ids = [{perms[c][b] for c, b in enumerate(row) if b >= 0} for row in T]
    assert all(len(s) == 1 for s in ids)  # no ghosts
    found = {next(iter(s)) for s in ids}
    assert 1 not in found  # a single view cannot be triangulated
    assert len(found - {0}) == 28  # all other markers are found


def test_camera_with_no_blobs():
    rng = np.random.default_rng(7)
    X = random_markers(rng, 20)
    pts, perms = shuffled_views(X, 0.05, rng)
    pts[3] = np.zeros((0, 2))
    T, w = match_views(CAMS, pts)
    assert len(T) == 20 and any("no blobs" in m and "cam4" in m for m in w)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 10_000))
def test_dlt_and_refinement_accuracy(seed):
    rng = np.random.default_rng(seed)
    X = random_markers(rng, 10)
    uv = project_ideal(CAMS, X)
    assert np.allclose(triangulate_dlt(CAMS, uv), X, atol=1e-6)  # noise-free: exact
    noisy = uv + rng.normal(0, 0.5, uv.shape)
    tri = refine_points(CAMS, noisy, sigma=0.5)
    dlt = triangulate_dlt(CAMS, noisy)
    # refinement never worse than DLT in reprojection; error ~ 0.5 px * 1.65 mm/px / sqrt(4)
    r_dlt = np.sqrt(np.nanmean(np.sum((project_ideal(CAMS, dlt) - noisy) ** 2, -1)))
    assert np.sqrt(np.mean(tri.rms_px**2)) <= r_dlt + 1e-9
    assert np.sqrt(np.mean(np.sum((tri.X - X) ** 2, 1))) < 1.0


def test_covariance_honesty_many_trials():
    rng = np.random.default_rng(8)
    nees = []
    for trial in range(400):
        X = random_markers(rng, 5, min_sep_mm=1)
        sig = rng.uniform(0.02, 0.2, (8, 5))
        seen = rng.random((8, 5)) < 0.7
        seen[:2] = True
        uv = project_ideal(CAMS, X) + rng.normal(0, 1, (8, 5, 2)) * sig[..., None]
        uv[~seen] = np.nan
        tri = refine_points(CAMS, uv, sigma=sig)
        e = tri.X - X
        nees += [ei @ np.linalg.solve(ci, ei) / 3 for ei, ci in zip(e, tri.cov)]
    # normalised error RMS: 1 for an honest covariance; 2000 samples -> +-0.03
    r = np.sqrt(np.mean(nees))
    assert 0.9 < r < 1.1, r


TEMPLATES = {
    "platform": {"platform.1": [80, 0, 0], "platform.2": [-40, 69, 0], "platform.3": [-40, -69, 10]},
    "leg1": {"leg1.1": [0, 0, 0], "leg1.2": [0, 0, 100], "leg1.3": [0, 20, 200]},
    "carriage1": {"carriage1.1": [0, 0, 0], "carriage1.2": [0, 60, 0]},
}


def _pose(rng, pts, shift):
    from scipy.spatial.transform import Rotation
    R = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix()
    return {k: R @ np.array(v, float) + shift for k, v in pts.items()}


def test_labelling_moving_bodies_with_priors_and_misses():
    rng = np.random.default_rng(9)
    mislabels = misses = 0
    for trial in range(30):
        world = {}
        world.update(_pose(rng, TEMPLATES["platform"], [0, 0, 230]))
        world.update(_pose(rng, TEMPLATES["leg1"], [300, 0, 0]))
        world.update(_pose(rng, TEMPLATES["carriage1"], [340, -30, -20]))
        priors = {k: v + rng.normal(0, 10, 3) for k, v in world.items()}  # nominal model, 10 mm off
        labels = list(world)
        drop = labels[rng.integers(len(labels))]  # one marker occluded
        keep = [l for l in labels if l != drop]
        pts = np.array([world[l] for l in keep]) + rng.normal(0, 0.05, (len(keep), 3))
        pts = np.vstack([pts, [[500, 500, 500]]])  # a stray point
        res = label_points(pts, TEMPLATES, priors)
        for l, i in res.labels.items():
            mislabels += i >= len(keep) or keep[i] != l
        misses += len(keep) - len(res.labels)
        assert len(pts) - 1 in res.unlabelled  # the stray is never forced
    assert mislabels == 0
    assert misses <= 30  # at most one extra miss per trial (partial 2-marker remnant without a unique prior)


def test_labelling_without_priors_symmetric_left_unlabelled():
    tri = {"tri": {"a": [0, 0, 0], "b": [50, 0, 0], "c": [25, 43.30127, 0]}}
    res = label_points(np.array(list(tri["tri"].values())), tri)
    assert res.labels == {} and res.warnings


def test_labelling_prefers_points_whose_views_agree():
    """A 2-marker body (a rail's pair) is fitted by one distance.  Glued by hand, the
    good pair is 1.5 mm off the designed distance; a mismatched 2-view point 5 mm off
    along an epipolar line happens to fit it to 0.2 mm (as_built_mini, phase2.2.4, rail2.2).
    Flagged suspect, it loses the label to the good point whatever the scores; unflagged,
    the better fit wins (the behaviour the flag corrects)."""
    body = {"rail": {"r1": [0.0, 0.0, 0.0], "r2": [0.0, 0.0, 100.0]}}
    priors = {"r1": np.array([0.0, 0.0, 0.0]), "r2": np.array([0.0, 0.0, 100.0])}
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 101.5], [0.0, 0.0, 100.2]])
    assert label_points(pts, body, priors).labels == {"r1": 0, "r2": 2}
    res = label_points(pts, body, priors, suspect=np.array([False, False, True]))
    assert res.labels == {"r1": 0, "r2": 1} and res.unlabelled == [2]
    # a suspect point still takes a label nothing better claims
    res = label_points(pts[[0, 2]], body, priors, suspect=np.array([False, True]))
    assert res.labels == {"r1": 0, "r2": 1}


def test_reconstruct_capture_end_to_end():
    from prs_mocap.reconstruction.capture import reconstruct_capture
    from prs_mocap.reconstruction.sensor import SensorModel
    rng = np.random.default_rng(10)
    X = random_markers(rng, 12, min_sep_mm=60)
    imgs = {c.name: render_markers(c, X) for c in CAMS}
    del imgs["cam5"]  # a missing render: warned, the rest reconstructs
    res = reconstruct_capture(imgs, CAMS, SensorModel(frames=40), seed=3, capture="t")
    assert any("cam5" in w for w in res.warnings)
    P = np.array([u["xyz"] for u in res.unlabelled])
    assert len(P) == 12
    d = np.linalg.norm(P[:, None] - X[None], axis=2).min(1)
    # mean of 40 frames: per-frame scatter ~0.03 mm/axis -> mean error << 0.05 mm
    assert np.sqrt(np.mean(d**2)) < 0.05
    js = res.to_json()
    assert js["capture"] == "t" and "scatter_mm" in js


def test_match_views_equals_the_reference():
    """match_views scores only the support sets that can still be selected (and
    refines all of them when a scoring batch may have stopped early); the tracks
    equal, element for element, those of the code it replaced
    (tests/correspondence_reference.py) on random scenes: 3-8 cameras, dropped
    views, centroid noise 0 / 0.03 / 0.3 px, stray blobs, close markers, and
    configurations without 2-view points or with min_views 3."""
    from tests import correspondence_reference as ref
    from prs_mocap.reconstruction.correspondence import MatchConfig
    from prs_mocap.reconstruction.synthetic import camera_ring, random_markers

    rng = np.random.default_rng(3)
    tracks = 0
    for t in range(60):
        cams = camera_ring(int(rng.integers(3, 9)), phase=rng.uniform(0, 1))
        X = random_markers(rng, int(rng.integers(3, 40)), min_sep_mm=float(rng.uniform(5, 40)))
        pts = []
        for c in cams:
            uv = c.project(X)
            keep = rng.random(len(uv)) > rng.uniform(0, 0.5)
            uv = uv[keep] + rng.normal(0, rng.choice([0, 0.03, 0.3]), (int(keep.sum()), 2))
            uv = np.r_[uv, rng.uniform([0, 0], [659, 493], (int(rng.integers(0, 6)), 2))]
            rng.shuffle(uv)
            pts.append(uv)
        cfg = MatchConfig(two_view=bool(t % 2), min_views=int(rng.integers(2, 4))) if t % 3 == 0 else MatchConfig()
        a, _ = ref.match_views(cams, pts, ref.MatchConfig(**vars(cfg)))
        b, _ = match_views(cams, pts, cfg)
        assert a.shape == b.shape and np.array_equal(a, b), t
        tracks += len(a)
    assert tracks > 600


def _three_view_points(n, rng, sigma=0.008):
    """n points seen by cam1, cam2, cam3 of the ring with Gaussian centroid noise
    (sigma px): tracks (n, 8) and per-camera mean centroids, as reconstruct_capture has them."""
    cams = camera_ring(8)
    X = random_markers(rng, n, min_sep_mm=5.0)
    uv = project_ideal(cams, X)                                       # (C, n, 2)
    tracks = -np.ones((n, len(cams)), int)
    tracks[:, :3] = np.arange(n)[:, None]
    mean_pts = [uv[c] + rng.normal(0.0, sigma, uv[c].shape) for c in range(len(cams))]
    return cams, X, tracks, mean_pts, np.full((len(cams), n), sigma)


def test_a_marginal_view_that_disagrees_is_dropped_and_a_good_one_kept():
    """cam5's view of leg3.1 in the planned as-built run: 3 views, that one biased by
    ~0.06 px against sigmas of 0.008 px. Each residual stays under the 5-sigma gate, but
    the point's chi-square (3 dof) is ~15 (p ~ 0.002): the view whose removal leaves
    the smallest chi-square is dropped when it is within marginal_mm of a hidden-view
    margin. A biased view that is not marginal, and a marginal view that agrees, are
    kept. Over noise-only points with one marginal view of three, the rule drops at
    most marginal_p (1 %) of them (when the test fails and the marginal view is the
    culprit): 20 of 2000 at most on average, 1-40 allowed (this draw is seeded)."""
    from prs_mocap.reconstruction.capture import ReconConfig, _drop_marginal_views, _drop_outlier_views
    rng = np.random.default_rng(3)
    cfg = ReconConfig()
    cams, X, tracks, mean_pts, sig = _three_view_points(2003, rng)
    for p, c in ((0, 2), (1, 2)):
        mean_pts[c][p] += np.array([0.045, 0.045])                    # 0.064 px off
    marginal = np.zeros(sig.shape, bool)
    marginal[2, 0] = True                                             # point 0: its biased view is marginal
    marginal[0, 1] = True                                             # point 1: a good view is marginal, not the biased one
    marginal[1, 3:] = True                                            # the rest: one good marginal view each
    tm, uvm, n_out = _drop_outlier_views(tracks, cams, mean_pts, sig, cfg)
    assert n_out == 0                                                 # under the 5-sigma gate
    kept0 = tracks.copy()
    tm, uvm, n = _drop_marginal_views(tracks, cams, mean_pts, sig, marginal, tm, cfg)
    assert tracks[0, 2] == -1 and (tracks[0, :2] >= 0).all()          # the biased marginal view went
    assert np.array_equal(tracks[1], kept0[1])                        # no marginal view to blame: kept
    dropped = int((tracks[3:] != kept0[3:]).sum())
    assert 1 <= dropped <= 40, dropped
    assert n == dropped + 1
    assert np.linalg.norm(tm.X[0] - X[0]) < 0.05                      # the point is right again
