"""Lens distortion rendered by Cycles' ray generation, in both runtimes.

The markers-only grid of tests/test_blender_render.py (98 markers filling the
image up to its corners, depth 1.7-2.4 m) seen by two cameras at the same place
with odd lenses of 4 px radial displacement at the image corner, one barrel
(principal point shifted) and one pincushion: the isolated
markers' intensity-weighted centroids must lie on the exact lens projection
(cameras/lens.py) as closely as today's pinhole figures, near the corners as well as
in the centre, and 4 px away from the pinhole projection there (so the test
fails if the lens is ignored or its sign convention flipped).
"""

import copy
import os

import numpy as np
import pytest

from tests import helpers as bh
from tests.helpers import RUNTIMES, run_job, tiny_job

from prs_mocap.cameras.lens import PolynomialLens, odd_polynomial, opencv_fit, theta_of_r
from prs_mocap.lab import render_check as rc
from prs_mocap.lab.render_check import grid_job

W, H = 659, 493
PIXEL_MM = 6.5241 / W
F_PX = 12.0 / PIXEL_MM
HALF_DIAG = np.hypot(W / 2, H / 2)
CORNER_PX = 4.0
# the acceptance figure: today's pinhole figure at 32 samples is ~0.007 px
RMS_PX = 0.015
SAMPLES = 32
SHIFT = (0.004, -0.003)          # principal point 2.6 px left, 2.0 px up of the centre


def lens_for(corner_px):
    """The odd lens of corner_px radial displacement at the half-diagonal (+ pincushion)."""
    return {"polynomial": odd_polynomial(F_PX, corner_px, HALF_DIAG, PIXEL_MM).tolist()}


def lens_job(run_dir):
    job = grid_job(run_dir)
    job["samples"] = SAMPLES
    job["write_visibility"] = False
    cam1 = job["cameras"][0]
    barrel = copy.deepcopy(cam1)
    barrel.update(name="barrel", shift_x=SHIFT[0], shift_y=SHIFT[1],
                  lens=lens_for(-CORNER_PX))
    pin = copy.deepcopy(cam1)
    pin.update(name="pincushion",
               lens=lens_for(CORNER_PX))
    job["cameras"] += [barrel, pin]
    job["captures"][0]["cameras"] = ["barrel", "pincushion"]
    return job


@pytest.fixture(scope="module", params=RUNTIMES)
def lens_run(request, tmp_path_factory):
    base = tmp_path_factory.mktemp("lens_" + request.param)
    job = lens_job(base / "RUN")
    run_job(request.param, job, str(base))
    return request.param, str(base / "RUN"), job


def test_lens_polynomial_is_an_odd_lens_opencv_follows():
    """cameras/lens.py odd_polynomial: odd (k0 = k2 = k4 = 0), the focal length on the axis,
    CORNER_PX of displacement at the corner (inward for barrel; float32 rounding of the
    coefficients moves it by < 1e-3 px), monotonic out to 1.3 half-diagonals, and the
    OpenCV radial model follows it: k1, k2, k3 to < 0.002 px anywhere in the image
    (measured 0.0001-0.0005 px at 3-4.8 px corners), which a quartic with even terms
    fitted to a Brown lens missed by 0.004-0.009 px (cameras/lens.py)."""
    for sign in (-1, 1):
        poly = odd_polynomial(F_PX, sign * CORNER_PX, HALF_DIAG, PIXEL_MM)
        assert poly[0] == poly[2] == poly[4] == 0.0
        assert abs(-poly[1] * F_PX * PIXEL_MM - 1) < 1e-6
        d = HALF_DIAG - F_PX * np.tan(theta_of_r(poly, HALF_DIAG * PIXEL_MM))
        assert abs(d - sign * CORNER_PX) < 1e-3, d
        r = np.linspace(0, 1.3 * HALF_DIAG, 500)
        assert np.all(np.diff(theta_of_r(poly, r * PIXEL_MM)) > 0)
        lens = PolynomialLens(poly, PIXEL_MM, (W - 1) / 2 + 3, (H - 1) / 2 - 2)
        _, dist, fit = opencv_fit(lens, W, H)
        assert fit["max_px"] < 0.002, fit
        assert np.sign(dist[0]) == sign


@pytest.mark.render
def test_lensed_centroids_on_exact_projection(lens_run):
    runtime, run_dir, job = lens_run
    cams = rc.load_truth_cameras(os.path.join(run_dir, "truth", "cameras.json"))
    mk = {m["label"]: (np.array(m["position_mm"])) for m in job["markers"]}   # grid body at identity
    for name in ("barrel", "pincushion"):
        cam = cams[name]
        assert cam["lens"]["model"] == "fisheye_lens_polynomial"
        img = rc.read_exr(os.path.join(run_dir, "renders", "grid", name + ".exr"))
        errs, _ = rc.match_markers(img, cam, mk)
        labels = sorted(errs)
        e = np.array([errs[k] for k in labels])
        r = np.hypot(e[:, 0], e[:, 1])
        uv, _ = rc.project(cam, [mk[k] for k in labels])
        cx, cy = cam["lens"]["principal_point_px"]
        rad = np.hypot(uv[:, 0] - cx, uv[:, 1] - cy)
        outer = rad > 0.8 * HALF_DIAG
        pin, _ = rc.project({k: v for k, v in cam.items() if k != "lens"}, [mk[k] for k in labels])
        bend = np.hypot(*(uv - pin).T)
        rms, rms_out = np.sqrt(np.mean(r ** 2)), np.sqrt(np.mean(r[outer] ** 2))
        print("\n%s %s: %d markers, RMS %.4f px (max %.4f); %d beyond 80 %% of the half-diagonal: "
              "RMS %.4f px; lens bend there %.2f-%.2f px"
              % (runtime, name, len(r), rms, r.max(), outer.sum(), rms_out, bend[outer].min(), bend[outer].max()))
        assert len(r) >= 80                 # isolated markers over the whole image
        assert outer.sum() >= 6
        assert bend[outer].max() > 2.5      # the lens matters there: a pinhole would be off by this
        assert rms < RMS_PX and rms_out < RMS_PX
        assert r.max() < 4 * RMS_PX


def test_lens_job_schema_rejects_positive_k1():
    """theta = -(k0 + k1 r + ..): a positive k1 would mirror the image (blender/job.py)."""
    import json
    import tempfile

    from blender.job import JobError, load_job
    job = lens_job("/tmp/none")
    job["cameras"][2]["lens"]["polynomial"][1] = 0.08
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "job.json")
        with open(p, "w") as f:
            json.dump(job, f)
        with pytest.raises(JobError, match=r"cameras\[2\]\.lens\.polynomial"):
            load_job(p)


@pytest.mark.render
@pytest.mark.parametrize("runtime", RUNTIMES)
def test_lensed_region_renders_equal_full_frame(runtime, tmp_path):
    """The render regions (projected bounding boxes) follow the lens: with lensed cameras
    (4 px barrel and 8 px pincushion at the corners) the composited region renders of the
    tiny manipulator job equal its full-frame renders bit for bit, and with part_samples
    1 no pixel appears outside the regions (tests/test_blender_render.py, pinhole)."""
    def lensed(job):
        for cam, (corner, sign) in zip(job["cameras"], ((CORNER_PX, -1), (2 * CORNER_PX, 1))):
            cam["lens"] = lens_for(sign * corner)
        return job
    full = lensed(tiny_job(tmp_path / "full", regions=False, probe=False, write_visibility=False))
    same = lensed(tiny_job(tmp_path / "same", probe=False, write_visibility=False))   # the probe: test_blender_render
    run_job(runtime, full, str(tmp_path / "full"))
    p = run_job(runtime, same, str(tmp_path / "same"))
    assert "regions," in p.stdout, p.stdout          # compositing exercised
    ref, a = bh.images(full["run_dir"]), bh.images(same["run_dir"])
    assert ref.keys() == a.keys() and len(ref) == 4
    for k, img in ref.items():
        assert img.max() > 0.5, k                     # markers in view
        assert np.array_equal(a[k], img), k
