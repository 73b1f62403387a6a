"""The whole chain, `prs-mocap run`, on a small capture plan: images in, parameters out.

(The blind analysis, from renders, design.toml and plan.json alone, is tested on
the as-built scene in tests/test_chain_as_built.py.)
"""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.helpers import prs_mocap

SCENE = "tests/data/mini.toml"


@pytest.fixture(scope="module")
def chain(tmp_path_factory) -> tuple[Path, str]:
    run = tmp_path_factory.mktemp("e2e") / "run"
    p = prs_mocap("run", SCENE, "--out", str(run), check=False)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    return run, p.stdout


@pytest.mark.render
def test_run_prints_table1_and_writes_every_stage(chain):
    run, out = chain
    assert "paper (Table 1)" in out and "A2" in out and "report:" in out
    for f in ("cameras/estimated.json", "cameras/covariance.json", "cameras/report.json", "results/parameters_paper.json",
              "results/parameters_ml.json", "results/evaluation.json", "results/report.html",
              "results/report.md", "results/markers.c3d", "results/cameras_anipose.toml", "results/timings.json"):
        assert (run / f).exists(), f


@pytest.mark.render
def test_rerun_is_resumable_and_does_nothing(chain):
    run, _ = chain
    p = prs_mocap("run", SCENE, "--out", str(run))
    assert p.stdout.count("done already") == 9


@pytest.mark.render
def test_chain_accuracy_through_the_images(chain):
    run, _ = chain
    ev = json.loads((run / "results" / "evaluation.json").read_text())
    rec = ev["reconstruction"]
    print(json.dumps({k: v for k, v in rec.items() if k != "captures"}), json.dumps(ev["cameras"])[:400])
    assert rec["misses"] == 0 and rec["mislabels"] == 0
    # estimated cameras from a 60-frame wand wave: labelled markers to a tenth of a millimetre
    assert rec["rms_mm"] < 0.1
    ml = ev["calibration"]["ml"]["errors"]
    print("ML errors", json.dumps(ml)[:600])
    # the smallest plan the calibration accepts, through estimated cameras: joints to 0.5 mm,
    # unit vectors to 0.05 deg (the full default plan does better; see the issue note)
    assert ml["max_point_mm"] < 0.5 and ml["max_axis_deg"] < 0.05


@pytest.mark.render
def test_planner_predicts_the_views_the_reconstruction_keeps(chain):
    """tests/helpers.py assert_planner_predicts_the_views_kept: within 20 %."""
    from tests.helpers import assert_planner_predicts_the_views_kept
    assert_planner_predicts_the_views_kept(chain[0])


@pytest.mark.render
def test_design_holds_no_truth(chain):
    """design.toml has no tolerances and no seed that could rebuild the as-built rig."""
    import tomllib
    run, _ = chain
    design = tomllib.loads((run / "design.toml").read_text())
    scene = tomllib.loads((run / "scene.toml").read_text())
    assert "tolerances" not in design and "seed" not in design and "render" not in design
    assert design["noise_seed"] != scene["seed"]
    assert "offset_mm" not in design["lframe"] and "layout_seed" not in design["markers"]


def test_analyse_names_a_missing_input(tmp_path):
    (tmp_path / "renders").mkdir()
    p = prs_mocap("analyse", str(tmp_path), check=False)
    assert p.returncode == 2 and "design.toml" in p.stderr and "plan.json" in p.stderr
