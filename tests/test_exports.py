"""C3D and aniposelib-TOML exports read back with labels, units and values intact."""
import json
import tomllib

import cv2
import ezc3d
import numpy as np

from prs_mocap.formats.exports import anipose_toml, reconstructed_trajectories, write_c3d
from prs_mocap.lab.jobs import nominal_camera
from prs_mocap.rig.scene import load_scene


def test_c3d_round_trip(tmp_path):
    rec = tmp_path / "reconstruction"
    rec.mkdir()
    rng = np.random.default_rng(1)
    truth = {}
    for k, cap in enumerate(["phase1.1", "phase1.2", "phase1.3"]):
        markers = {f"leg1.{j}": {"xyz": (rng.normal(size=3) * 300).tolist(), "cov": np.eye(3).tolist(),
                                 "n_views": 4, "rms_px": 0.01} for j in (1, 2, 3) if not (k == 1 and j == 2)}
        truth[cap] = markers
        (rec / f"{cap}.json").write_text(json.dumps({"capture": cap, "markers": markers, "unlabelled": []}))
    caps, labels, X = reconstructed_trajectories(tmp_path, ["phase1.1", "phase1.2", "phase1.3", "phase1.4"])
    assert caps == ["phase1.1", "phase1.2", "phase1.3"] and labels == ["leg1.1", "leg1.2", "leg1.3"]
    write_c3d(tmp_path / "m.c3d", labels, X, 60.0, caps)
    c = ezc3d.c3d(str(tmp_path / "m.c3d"))
    assert c["parameters"]["POINT"]["LABELS"]["value"] == labels
    assert c["parameters"]["POINT"]["UNITS"]["value"] == ["mm"]
    assert c["parameters"]["POINT"]["RATE"]["value"][0] == 60.0
    assert c["parameters"]["PRS_MOCAP"]["CAPTURES"]["value"] == caps
    P = c["data"]["points"][:3]
    # C3D stores float32: 1e-4 mm is float32 resolution at ~1 m
    assert np.allclose(P[:, [0, 2]], X[:, [0, 2]], atol=1e-4)
    assert np.isnan(P[:, 1, 1]).all() and np.allclose(P[:, 1, [0, 2]], X[:, 1, [0, 2]], atol=1e-4)
    assert c["data"]["meta_points"]["residuals"][0, 1, 1] < 0      # the missing marker is invalid


def test_anipose_toml_reprojects_like_our_cameras():
    scene = load_scene("scenes/vandriel2009.toml")
    cams = [nominal_camera(s, scene) for s in scene.cameras.camera]
    t = tomllib.loads(anipose_toml(cams))
    X = np.array([[10.0, -40.0, 200.0], [300.0, 100.0, 20.0]])
    for k, cam in enumerate(cams):
        d = t[f"cam_{k}"]
        assert d["name"] == cam.name and d["size"] == [659, 493]
        uv, _ = cv2.projectPoints(X, np.array(d["rotation"]), np.array(d["translation"]),
                                  np.array(d["matrix"]), np.array(d["distortions"]))
        assert np.abs(uv.reshape(-1, 2) - cam.project(X)).max() < 1e-6


def test_per_trial_c3d_export(tmp_path):
    """RUN/results/trials/<capture>.c3d from the kept per-frame points: every frame, subject-prefixed
    labels, gaps as invalid points; captures without per-frame points are skipped."""
    from prs_mocap.formats.c3d_trials import read_trial
    from prs_mocap.formats.exports import export_trials
    from prs_mocap.reconstruction.trials import Trial, save_npz

    rng = np.random.default_rng(3)
    X = rng.normal(0, 300, (1, 2, 3)) + rng.normal(0, 0.02, (30, 2, 3))
    X[4:7, 1] = np.nan
    save_npz(tmp_path / "reconstruction" / "frames" / "phase1.1.npz", Trial(["leg1.1", "rail2.2"], X, 60.0))
    written = export_trials(tmp_path, ["phase1.1", "phase1.2"])
    assert written == [tmp_path / "results" / "trials" / "phase1.1.c3d"]
    ct = read_trial(written[0])
    assert ct.raw_labels == ["PRS:leg1.1", "PRS:rail2.2"] and ct.trial.rate_hz == 60.0 and ct.trial.frames == 30
    assert ct.gaps == 3 and np.isnan(ct.trial.X[4:7, 1]).all()
    ok = np.isfinite(X[..., 0])
    assert np.abs(ct.trial.X[ok] - X[ok]).max() < 1e-4      # float32 at < 1 m
