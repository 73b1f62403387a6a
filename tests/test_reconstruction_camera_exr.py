"""Camera model, camera files and EXR reading."""
import json

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from prs_mocap.cameras.model import CameraFileError, load_cameras, save_cameras, fundamental_matrix
from prs_mocap.reconstruction.exr import ExrError, read_render, write_exr
from prs_mocap.reconstruction.synthetic import camera_ring


def test_project_matches_opencv():
    import cv2
    cam = camera_ring(dist=[-0.2, 0.05, 1e-3, -5e-4, 0.01])[2]
    X = np.random.default_rng(0).uniform(-300, 300, (50, 3)) + [0, 0, 150]
    rvec, _ = cv2.Rodrigues(cam.R)
    ref, _ = cv2.projectPoints(X, rvec, cam.t, cam.K, cam.dist)
    # same model as OpenCV: agreement to float precision
    assert np.allclose(cam.project(X), ref[:, 0], atol=1e-8)


@settings(max_examples=30, deadline=None)
@given(st.floats(-0.3, 0.3), st.floats(-0.1, 0.1), st.floats(-2e-3, 2e-3))
def test_undistort_inverts_distort(k1, k2, p1):
    cam = camera_ring(dist=[k1, k2, p1, 0.0, 0.0])[0]
    X = np.random.default_rng(1).uniform(-250, 250, (40, 3)) + [0, 0, 150]
    uv = cam.project(X)
    ideal = cam.project(X, distort=False)
    # iteration converges to 1e-6 px inside the image
    assert np.allclose(cam.undistort_points(uv), ideal, atol=1e-6)
    rays = cam.rays(uv)
    d = X - cam.center
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    assert np.allclose(rays, d, atol=1e-9)


def test_fundamental_matrix_epipolar_zero():
    cams = camera_ring()
    X = np.random.default_rng(2).uniform(-300, 300, (20, 3))
    a, b = cams[0], cams[3]
    xa = np.hstack([a.project(X), np.ones((20, 1))])
    xb = np.hstack([b.project(X), np.ones((20, 1))])
    F = fundamental_matrix(a, b)
    l = xa @ F.T
    d = np.abs((l * xb).sum(1)) / np.linalg.norm(l[:, :2], axis=1)
    assert d.max() < 1e-8  # px


def test_camera_file_roundtrip_and_errors(tmp_path):
    cams = camera_ring()
    p = tmp_path / "cams.json"
    save_cameras(p, cams)
    back = load_cameras(p)
    assert [c.name for c in back] == [c.name for c in cams]
    assert np.allclose(back[3].R, cams[3].R) and np.allclose(back[3].t, cams[3].t)
    data = json.loads(p.read_text())
    del data[1]["K"]
    p.write_text(json.dumps(data))
    with pytest.raises(CameraFileError, match=r"cams.json.*cam2.*'K'"):
        load_cameras(p)
    data[1]["K"] = [[1, 0], [0, 1]]
    p.write_text(json.dumps(data))
    with pytest.raises(CameraFileError, match="'K'"):
        load_cameras(p)
    p.write_text("{not json")
    with pytest.raises(CameraFileError, match="not valid JSON"):
        load_cameras(p)
    with pytest.raises(CameraFileError, match="not found"):
        load_cameras(tmp_path / "missing.json")


def test_exr_read_y_rgb_and_corrupt(tmp_path):
    import OpenEXR
    img = np.random.default_rng(0).random((493, 659)).astype(np.float32)
    run = tmp_path / "RUN"
    (run / "renders" / "phase1.1").mkdir(parents=True)
    write_exr(run / "renders" / "phase1.1" / "cam1.exr", img)
    assert np.array_equal(read_render(run, "phase1.1", "cam1"), img)
    rgb = np.stack([img, 2 * img, 3 * img], -1)
    with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}, {"RGB": rgb}) as f:
        f.write(str(run / "renders" / "phase1.1" / "cam2.exr"))
    assert np.allclose(read_render(run, "phase1.1", "cam2"), 2 * img, rtol=1e-6)
    (run / "renders" / "phase1.1" / "cam3.exr").write_bytes(b"\x76\x2f\x31\x01garbage")
    with pytest.raises(ExrError, match=r"capture 'phase1.1' camera 'cam3'"):
        read_render(run, "phase1.1", "cam3")
    with pytest.raises(ExrError, match=r"camera 'cam4'.*not found"):
        read_render(run, "phase1.1", "cam4")
