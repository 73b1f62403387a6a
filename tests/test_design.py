"""RUN/design.toml and RUN/plan.json: what the analysis side knows, and only that."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from prs_mocap.rig.as_built import as_built_geometry, glued_markers
from prs_mocap.rig.design import Design, DesignError, design_files, load_design, parse_plan
from prs_mocap.rig.kinematics import forward
from prs_mocap.rig.scene import SceneError, load_scene

BUILT = load_scene("scenes/as_built.toml")


def _write(tmp_path, scene):
    d = Design.from_scene(scene)
    toml, plan = design_files(scene, d.markers, d.captures)
    (tmp_path / "design.toml").write_text(toml)
    (tmp_path / "plan.json").write_text(plan)
    return d, load_design(tmp_path / "design.toml", tmp_path / "plan.json")


def test_design_round_trip_is_exact(tmp_path):
    d, loaded = _write(tmp_path, BUILT)
    assert loaded.markers.labels == d.markers.labels and loaded.markers.bodies == d.markers.bodies
    np.testing.assert_array_equal(loaded.markers.local, d.markers.local)       # repr floats round-trip
    assert [c.id for c in loaded.captures] == [c.id for c in d.captures]
    np.testing.assert_array_equal(np.array([c.q for c in loaded.captures]), np.array([c.q for c in d.captures]))
    for a, b in zip(loaded.geometry.legs, d.geometry.legs):
        np.testing.assert_array_equal(a.rail_origin, b.rail_origin)
        assert a.leg_length == b.leg_length and a.q_offset == 0.0
    assert loaded.scene.cameras == d.scene.cameras and loaded.scene.sensor == d.scene.sensor


def test_design_carries_the_lframe_capture_length_not_its_render(tmp_path):
    """How long the L-frame was recorded is the user's (it weights the L-frame in the bundle:
    prs_mocap.cameras.calibration.wand.lframe_centroid_sigma_px); how it was rendered, and where it was laid, is not."""
    import dataclasses as dc
    scene = dc.replace(BUILT, lframe=dc.replace(BUILT.lframe, frames=600, samples=64))
    _, loaded = _write(tmp_path, scene)
    lf = loaded.scene.lframe
    assert lf.frames == 600 and lf.samples != 64 and lf.y_arm_markers_mm == BUILT.lframe.y_arm_markers_mm
    assert lf.placement_offset_mm == 0 and lf.placement_yaw_deg == 0 and lf.placement_tilt_deg == 0


def test_design_cannot_rebuild_the_truth(tmp_path):
    _, loaded = _write(tmp_path, BUILT)
    text = (tmp_path / "design.toml").read_text()
    assert "[tolerances]" not in text and f"seed = {BUILT.seed}" not in text
    assert loaded.scene.seed != BUILT.seed
    # whatever the analysis does with the design, the as-built draw of it is the design itself
    truth = as_built_geometry(BUILT)
    rebuilt = as_built_geometry(loaded.scene)
    assert max(np.abs(a.rail_origin - b.rail_origin).max() for a, b in zip(rebuilt.legs, loaded.geometry.legs)) == 0
    assert max(np.abs(a.rail_origin - b.rail_origin).max() for a, b in zip(truth.legs, loaded.geometry.legs)) > 0.1


def test_markers_are_glued_off_their_design():
    """[markers] placement_mm draws each marker's gluing error; the design keeps the intended spot."""
    import dataclasses
    sc = dataclasses.replace(BUILT, markers=dataclasses.replace(BUILT.markers, placement_mm=1.0))
    d = Design.from_scene(sc)
    err = glued_markers(sc, d.markers).local - d.markers.local
    # 3 x 29 draws of N(0, 1 mm): their RMS is 1 mm to within ~15 % (4 sigma of the chi estimate)
    assert 0.85 < np.sqrt(np.mean(err ** 2)) < 1.15
    ideal = dataclasses.replace(sc, markers=dataclasses.replace(sc.markers, placement_mm=0.0))
    np.testing.assert_array_equal(glued_markers(ideal, d.markers).local, d.markers.local)


def test_analysis_side_never_imports_the_as_built_model():
    code = ("import sys, prs_mocap.stages.reconstruct, prs_mocap.stages.calibrate, prs_mocap.stages.calibrate_cameras, "
            "prs_mocap.reports.run_report, prs_mocap.reports.evaluation, prs_mocap.formats.exports, prs_mocap.calibration.api, prs_mocap.reconstruction.capture; "
            "print(sorted(m for m in sys.modules if m in ('prs_mocap.rig.as_built', 'prs_mocap.lab.jobs', 'prs_mocap.lab.truth_export')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


@pytest.mark.parametrize("text, msg", [
    ('{"version": 2, "captures": []}', "version 1"),
    ('{"version": 1, "captures": [{"id": "a", "kind": "phase1", "q_mm": [1, 2]}]}', "q_mm must be 3"),
    ('{"version": 1, "captures": [{"id": "a", "kind": "phase1", "q_mm": [1, 2, 3]}, '
     '{"id": "a", "kind": "phase1", "q_mm": [1, 2, 3]}]}', "duplicate capture id 'a'"),
    ('{"version": 1, "captures": [{"kind": "phase1"', "not valid JSON"),
])
def test_bad_plan_names_the_file_and_the_problem(text, msg):
    with pytest.raises(DesignError, match=msg) as e:
        parse_plan(text, "RUN/plan.json")
    assert "RUN/plan.json" in str(e.value)


def test_bad_design_names_the_file_and_key(tmp_path):
    _write(tmp_path, BUILT)
    p = tmp_path / "design.toml"
    p.write_text(p.read_text().replace("leg_length_mm = 306.555", "leg_length_mm = -1.0"))
    with pytest.raises(SceneError, match=r"design.toml: key 'manipulator.leg_length_mm'"):
        load_design(p, tmp_path / "plan.json")
    _write(tmp_path, BUILT)
    (tmp_path / "plan.json").unlink()
    with pytest.raises(DesignError, match="plan.json: plan file not found"):
        load_design(p, tmp_path / "plan.json")


@pytest.mark.parametrize("seed", [4242, 7, 99])
def test_markers_glued_by_hand_are_labelled_from_the_design(seed):
    """Labelling by the designed templates copes with 1 mm gluing errors (every capture,
    every marker right), given the gluing spec in design.toml; seeds beyond the scene's."""
    import dataclasses

    from prs_mocap.lab.jobs import Lab
    from prs_mocap.reconstruction.labelling import LabelConfig, label_points
    from prs_mocap.rig.bodies import body_transforms
    sc = dataclasses.replace(BUILT, seed=seed)
    lab = Lab.from_scene(sc)
    d = lab.design
    cfg = LabelConfig.for_placement(sc.markers.placement_mm)
    assert sc.markers.placement_mm == 1.0
    for cap in d.captures:
        X = lab.markers.world(lab.transforms(cap))            # where the glued markers really are
        g = d.geometry
        prior = d.markers.world(body_transforms(g, cap.q, forward(g, cap.q, check=False)))
        res = label_points(X, d.templates(), dict(zip(d.markers.labels, prior)), cfg)
        assert {lb: int(i) for lb, i in res.labels.items()} == {lb: k for k, lb in enumerate(d.markers.labels)}, cap.id
