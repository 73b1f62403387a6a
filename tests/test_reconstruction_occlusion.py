"""Views a known body may hide or glint into (reconstruction/occlusion.py), by construction."""
from __future__ import annotations

import numpy as np

from prs_mocap.reconstruction.occlusion import Solid, clearance_mm, glint_clearance_mm

CAM = np.array([[0.0, 0.0, 2000.0]])          # looking down at the origin from 2 m
R = 7.0


def _cyl_x(y: float, z: float, radius: float = 12.0, half: float = 150.0) -> Solid:
    """A cylinder along world x through (0, y, z)."""
    M = np.eye(4)
    M[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]     # local z -> world x
    M[:3, 3] = [0.0, y, z]
    return Solid("cylinder", M, np.array([radius, half]))


def test_a_bar_across_the_sight_line_hides_the_marker():
    X = np.zeros((1, 3))
    # a 12 mm bar 100 mm above the marker, offset sideways by d: clearance = gap to the bar
    # (0 where the sight line runs inside it) less the cone radius, 7 mm narrowed by 0.35 mm
    for d, expect in ((0.0, -6.65), (25.0, 6.35), (60.0, 41.35)):
        c = clearance_mm(CAM, X, R, [_cyl_x(d, 100.0)])[0, 0]
        # sampling the sight line every 2 mm
        assert abs(c - expect) < 0.3, (d, c)


def test_a_body_behind_the_marker_does_not_hide_it():
    X = np.zeros((1, 3))
    assert clearance_mm(CAM, X, R, [_cyl_x(0.0, -40.0)])[0, 0] > 20.0


def test_a_cylinder_behind_glints_into_the_disc_only_where_it_faces_the_camera():
    X = np.zeros((1, 3))
    # straight below the marker the cylinder's glint line (its top) is on the line of sight
    assert glint_clearance_mm(CAM, X, R, [_cyl_x(0.0, -40.0)])[0, 0] < -R + 0.5
    # shifted sideways by 40 mm its glint line stays near y = 40 * (1 - 12/2040): 33 mm from the disc
    g = glint_clearance_mm(CAM, X, R, [_cyl_x(40.0, -40.0)])[0, 0]
    assert abs(g - (40.0 * 2000 / 2040 - R)) < 1.0, g


def test_box_distance_is_exact():
    box = Solid("box", np.eye(4), np.array([10.0, 20.0, 30.0]))
    P = np.array([[0, 0, 0], [15, 0, 0], [13, 24, 0], [0, 0, -31]], float)
    np.testing.assert_allclose(box.distance(P), [0, 5, 5, 1])


def test_keep_two_views_drops_riskiest_first_and_keeps_two():
    """The rule the reconstruction drops hidden views by and the planner predicts them by:
    against a plain loop (riskiest first, stop at two views) on random patterns."""
    from prs_mocap.reconstruction.occlusion import keep_two_views
    rng = np.random.default_rng(5)
    seen = rng.random((400, 8)) < 0.7
    clear = rng.normal(0, 3, (400, 8))
    kept = keep_two_views(seen, clear)
    for s, c, k in zip(seen, clear, kept):
        ref = s.copy()
        for j in np.argsort(c):
            if ref.sum() <= 2:
                break
            if s[j] and c[j] < 0:
                ref[j] = False
        assert np.array_equal(k, ref), (s, c, k, ref)
    assert (kept <= seen).all() and (kept.sum(1) >= np.minimum(seen.sum(1), 2)).all()
