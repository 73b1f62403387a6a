"""Table 1 of van Driel & Carretero (2009) reproduced on exact marker positions, by both methods.

The exact markers are generated here from rig (design = as-built for scene
vandriel2009): forward kinematics per capture, body transforms, marker set.
Each value must match the printed one to the printed digits, i.e. within half
a unit of the last printed digit (a value that rounds to the printed text).
One exception, explained in docs/architecture.md ("Conventions"): S_2,y and S_3,y are printed as
-+71.7953 (= 82.8996 x 0.86605, sin 60 deg rounded) while the exact geometry
gives -+71.7931; those two are checked to 0.003 mm.
"""
from __future__ import annotations

import numpy as np
import pytest

from prs_mocap.calibration import calibrate
from prs_mocap.calibration.simulate import simulate_observations
from prs_mocap.rig.as_built import as_built_geometry
from prs_mocap.rig.geometry import design_geometry
from prs_mocap.rig.scene import load_scene
from prs_mocap.rig.schedules import manipulator_captures

# Table 1, "Calibration results" column, as printed, with the number of printed decimals
TABLE1 = {
    "s_p": ([[-1, 0, 0], [0.5, 0.8660, 0], [0.5, -0.8660, 0]], 4),
    "s_r": ([[0, 1, 0], [-0.8660, 0.5, 0], [0.8660, 0.5, 0]], 4),
    "A": ([[344.545, 0, 0], [-689.09, 0, 0], [-689.09, 0, 0]], 4),
    "S": ([[82.8996, 0, 230.9006], [-41.4498, -71.7953, 230.9006], [-41.4498, 71.7953, 230.9006]], 4),
    "l": ([306.555, 306.555, 306.555], 3),
    "r_p": (82.8996, 4),
    "alpha_deg": (120.0000, 4),
    "beta_deg": (240.0000, 4),
}


@pytest.fixture(scope="module")
def setup():
    scene = load_scene("scenes/vandriel2009.toml")
    design = design_geometry(scene)
    geom = as_built_geometry(scene)          # equals the design: all tolerances are 0
    caps = manipulator_captures(scene, design)
    obs = simulate_observations(scene, geom, caps)          # exact marker centres
    return scene, caps, obs


@pytest.fixture(scope="module", params=["paper", "ml"])
def result(request, setup):
    scene, caps, obs = setup
    return request.param, calibrate(request.param, obs, caps, scene)


@pytest.mark.parametrize("key", list(TABLE1))
def test_table1_value(result, key):
    method, res = result
    printed, decimals = TABLE1[key]
    got = np.asarray(res[key], dtype=float)
    want = np.asarray(printed, dtype=float)
    tol = np.full(want.shape, 0.5 * 10.0 ** -decimals)   # rounds to the printed digits
    if key == "A":
        # printed with 3 (344.545) and 2 (-689.09) decimals: that many digits
        tol = np.array([[5e-4, 5e-4, 5e-4], [5e-3, 5e-4, 5e-4], [5e-3, 5e-4, 5e-4]])
    if key == "S":
        tol[1, 1] = tol[2, 1] = 0.003     # the printed S_y of legs 2 and 3 is inconsistent (docs/architecture.md)
    err = np.abs(got - want)
    assert np.all(err <= tol), f"{method}: {key} = {got.round(6).tolist()} vs Table 1 {printed}; err {err.max():.3g}"


def test_exact_geometry_is_tighter(result):
    """Beyond the printed digits: exact data give the exact geometry to ~1e-9 (numerics only)."""
    method, res = result
    assert abs(res["S"][1][1] + 82.8996 * np.sqrt(3) / 2) < 1e-8
    assert abs(res["S"][0][2] - 230.9006) < 5e-5
    assert np.allclose(res["l"], 306.555, atol=1e-8)


def test_ml_extras_on_exact_data(setup):
    scene, caps, obs = setup
    res = calibrate("ml", obs, caps, scene)
    assert res["residual_rms_mm"] < 1e-9            # exact data, exact model
    assert res["rank"] == res["n_parameters"] - len(res["fixed_parameters"])
    assert res["rank_deficient_fixed"] == []        # the explicit gauge removes every redundancy
    assert np.isfinite(res["observability"]["condition"]) and res["observability"]["O1"] > 0
    assert np.allclose(res["q_offset"], 0.0, atol=1e-8)
