"""`prs-mocap import-c3d`: trials written by another C3D writer (the `c3d` package),
in metres, with subject prefixes, shuffled labels and gaps, become the run's
reconstructions; `calibrate` then runs unchanged; bad input is refused with the
file named and leaves the run folder as it was."""
import json
from pathlib import Path

import c3d
import numpy as np
import pytest

from prs_mocap.formats.c3d_import import import_c3d
from prs_mocap.cli import main
from prs_mocap.common.io import read_json
from prs_mocap.reconstruction.trials import TrialConfig
from tests.test_c3d_trials import reference_cov
from prs_mocap.rig.bodies import body_transforms
from prs_mocap.rig.design import Design, design_files
from prs_mocap.rig.as_built import as_built_geometry, glued_markers
from prs_mocap.rig.kinematics import forward
from prs_mocap.rig.scene import load_scene

# the c3d package warns that a trial without analog channels has none
pytestmark = pytest.mark.filterwarnings("ignore:No analog data found")

SCENE = "scenes/as_built.toml"      # manipulator tolerances and hand-glued markers: the design is not the truth


@pytest.fixture(scope="module")
def lab():
    scene = load_scene(SCENE)
    design = Design.from_scene(scene)
    return scene, design, as_built_geometry(scene), glued_markers(scene, design.markers)


def true_markers(lab, q) -> dict[str, np.ndarray]:
    """Where the glued markers are on the as-built manipulator at commanded q (mm, world)."""
    _, design, built, glued = lab
    X = glued.world(body_transforms(built, q, forward(built, q)))
    return dict(zip(glued.labels, X))


def write_inputs(folder: Path, lab, captures) -> tuple[Path, Path]:
    _, design, _, _ = lab
    folder.mkdir(parents=True, exist_ok=True)
    toml, plan = design_files(design.scene, design.markers, captures)
    (folder / "design.toml").write_text(toml)
    (folder / "plan.json").write_text(plan)
    return folder / "design.toml", folder / "plan.json"


def write_c3d_package(path: Path, labels: list[str], X_mm: np.ndarray, rate: float = 100.0,
                      zero_gaps: np.ndarray | None = None) -> None:
    """A trial as the independent `c3d` package writes it: metres; NaN -> residual -1 (a gap);
    ``zero_gaps`` (F, n) written as exact zeros with residual 0 (the other gap convention)."""
    w = c3d.Writer(point_rate=rate, point_units="m   ")
    F, n, _ = X_mm.shape
    for f in range(F):
        p = np.zeros((n, 5), np.float32)
        ok = np.isfinite(X_mm[f]).all(axis=1)
        p[ok, :3] = X_mm[f, ok] / 1000.0
        p[~ok, 3] = -1.0
        if zero_gaps is not None:
            p[zero_gaps[f], :4] = 0.0
        w.add_frames([(p, np.zeros((0, 0), np.float32))])
    w.set_point_labels(labels)
    with open(path, "wb") as h:
        w.write(h)


def test_trials_from_another_writer_import_correctly(tmp_path, lab):
    _, design, _, _ = lab
    cap = design.captures[0]
    d, p = write_inputs(tmp_path / "in", lab, [cap])
    truth = true_markers(lab, cap.q)
    labels = list(truth)
    rng = np.random.default_rng(4)
    F = 40
    order = rng.permutation(len(labels))                        # any order
    X = np.stack([truth[labels[k]] for k in order])[None] + rng.normal(0, 0.02, (F, len(labels), 3))
    names = [f"PRS:{labels[k]}" for k in order] + ["*7"]          # a subject prefix, one unlabelled trajectory
    X = np.concatenate([X, np.full((F, 1, 3), 250.0) + rng.normal(0, 0.02, (F, 1, 3))], axis=1)
    j_gap, j_drop, j_zero = 0, 1, 2                              # columns of the file
    X[3:9, j_gap] = np.nan                                        # 6 frames of gap (residual -1)
    X[:30, j_drop] = np.nan                                       # seen in 10 of 40 frames: dropped
    zero = np.zeros((F, X.shape[1]), bool)
    zero[[0, 5, 11], j_zero] = True                               # gaps written as zeros
    trials = tmp_path / "trials"
    trials.mkdir()
    write_c3d_package(trials / f"{cap.id}.c3d", names, X, zero_gaps=zero)
    out = tmp_path / "RUN"
    cfg = TrialConfig(cov_floor_mm=0.004, common_ratio=0.05)
    src = import_c3d(d, p, [trials], out, cfg, log=lambda *_: None)
    rec = read_json(out / "reconstruction" / f"{cap.id}.json")
    lab_gap, lab_drop, lab_zero = (labels[order[j]] for j in (j_gap, j_drop, j_zero))
    assert lab_drop not in rec["markers"] and lab_drop in src["captures"][cap.id]["dropped"]
    assert any(lab_drop in w for w in rec["warnings"])
    assert sorted(rec["markers"]) == sorted(set(labels) - {lab_drop})
    assert rec["frames"] == F and len(rec["unlabelled"]) == 1
    assert rec["markers"][lab_gap]["frames"] == F - 6 and rec["markers"][lab_zero]["frames"] == F - 3
    kept = [j for j, k in enumerate(order) if labels[k] != lab_drop]
    seen = {j: np.isfinite(X[:, j, 0]) & ~zero[:, j] for j in kept}
    ref = reference_cov([np.cov(X[seen[j], j].T) for j in kept], [seen[j].sum() for j in kept], 0.05, 0.004)
    for j, cov in zip(kept, ref):
        m = rec["markers"][labels[order[j]]]
        # metres in the file -> mm; float32 of ~0.5 m is 3e-8 m = 3e-5 mm
        assert np.abs(np.asarray(m["xyz"]) - X[seen[j], j].mean(0)).max() < 1e-4
        # float32 moves the 0.02 mm scatter by ~3e-5 mm: 1e-3 relative
        assert np.allclose(m["cov"], cov, rtol=1e-3)
        assert m["n_views"] is None
    assert src["captures"][cap.id]["units"] == "m" and src["captures"][cap.id]["subjects"] == ["PRS"]
    assert (out / "design.toml").read_bytes() == d.read_bytes()
    assert (out / "plan.json").read_bytes() == p.read_bytes()
    assert "mocap system" in src["world_frame"]


def test_imported_trials_calibrate_unchanged(tmp_path, lab):
    """The whole plan as noisy C3D trials of the as-built rig: ML from the imported folder finds the
    truth within its standard errors (the first-order normalised errors of `evaluate`: none beyond
    4.5 over ~30 parameters, a 4.5-sigma excursion has probability ~2e-4 in 30 Gaussian draws, and
    RMS 0.6-1.5; a units, label or frame mix-up moves parameters by tens of SEs)."""
    from prs_mocap.reports.evaluation import normalised_errors
    from prs_mocap.stages.calibrate import calibrate_run
    from prs_mocap.rig.truth import truth_parameters

    _, design, built, _ = lab
    d, p = write_inputs(tmp_path / "in", lab, design.captures)
    rng = np.random.default_rng(11)
    trials = tmp_path / "trials"
    trials.mkdir()
    for cap in design.captures:
        truth = true_markers(lab, cap.q)
        labels = list(truth)
        X = np.stack(list(truth.values()))[None] + rng.normal(0, 0.02, (20, len(labels), 3))
        write_c3d_package(trials / f"{cap.id}.c3d", [f"PRS:{lb}" for lb in labels], X)
    out = tmp_path / "RUN"
    assert main(["import-c3d", str(d), str(p), str(trials), "--out", str(out)]) == 0
    calibrate_run(out, "ml")
    ne = normalised_errors(read_json(out / "results" / "parameters_ml.json"), truth_parameters(built))
    assert ne["n"] > 25
    assert ne["max_abs"] < 4.5 and 0.6 < ne["rms"] < 1.5, ne
    # the report runs unchanged and says whose world frame the parameters are in
    from prs_mocap.reports.run_report import build_report
    calibrate_run(out, "paper")
    md = build_report(out)[0].read_text()
    assert "## Calibrated parameters" in md and "## Markers from C3D trials" in md
    assert "the mocap system's (its L-frame / wand origin), not the manipulator base frame" in md
    assert "covariance S / n + 0.05 s P + (0 mm)^2 I" in md and "P the mean scatter shape of the trial" in md
    assert f"| {design.captures[0].id} | {design.captures[0].id}.c3d | 20 | 100 | m | 24 |" in md


def _snapshot(folder: Path) -> dict:
    return {f.relative_to(folder): f.read_bytes() for f in folder.rglob("*") if f.is_file()}


@pytest.fixture
def imported(tmp_path, lab):
    """A run folder with a good import of two captures, and the inputs it came from."""
    _, design, _, _ = lab
    caps = list(design.captures[:2])
    d, p = write_inputs(tmp_path / "in", lab, caps)
    trials = tmp_path / "trials"
    trials.mkdir()
    rng = np.random.default_rng(2)
    for cap in caps:
        truth = true_markers(lab, cap.q)
        X = np.stack(list(truth.values()))[None] + rng.normal(0, 0.02, (20, len(truth), 3))
        write_c3d_package(trials / f"{cap.id}.c3d", [f"PRS:{lb}" for lb in truth], X)
    out = tmp_path / "RUN"
    import_c3d(d, p, [trials], out, log=lambda *_: None)
    return d, p, trials, out, caps


def test_missing_trial_names_the_capture_and_file(imported, capsys):
    d, p, trials, out, caps = imported
    before = _snapshot(out)
    (trials / f"{caps[1].id}.c3d").unlink()
    assert main(["import-c3d", str(d), str(p), str(trials), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{caps[1].id} -> {caps[1].id}.c3d" in err and str(p) in err and err.count("\n") == 1
    assert _snapshot(out) == before


def test_unknown_label_listed_with_the_file(imported, capsys):
    d, p, trials, out, caps = imported
    before = _snapshot(out)
    bad = trials / f"{caps[1].id}.c3d"
    X = np.zeros((20, 2, 3)) + 100.0
    write_c3d_package(bad, ["PRS:platform.1", "PRS:leg9.4"], X)
    assert main(["import-c3d", str(d), str(p), str(trials), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "PRS:leg9.4" in err and "not in the design" in err and "platform.1," not in err.split("(")[0]
    assert _snapshot(out) == before


def test_too_few_frames_names_the_file(imported, capsys):
    d, p, trials, out, caps = imported
    before = _snapshot(out)
    bad = trials / f"{caps[0].id}.c3d"
    write_c3d_package(bad, ["PRS:platform.1"], np.zeros((4, 1, 3)) + 100.0)
    assert main(["import-c3d", str(d), str(p), str(trials), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "4 frames, fewer than the 10" in err
    assert _snapshot(out) == before


def test_bad_settings_refused_in_one_line(imported, capsys):
    d, p, trials, out, _ = imported
    before = _snapshot(out)
    assert main(["import-c3d", str(d), str(p), str(trials), "--out", str(out), "--min-frames", "1"]) == 2
    err = capsys.readouterr().err
    assert "min frames must be >= 2" in err and err.count("\n") == 1
    assert _snapshot(out) == before


def test_trial_key_in_the_plan_and_a_different_design_refused(imported, tmp_path):
    d, p, trials, out, caps = imported
    plan = json.loads(p.read_text())
    p2 = tmp_path / "renamed" / "plan.json"
    p2.parent.mkdir()
    for k, e in enumerate(plan["captures"]):      # a plan naming its trials, beside the plan
        (trials / f"{e['id']}.c3d").rename(p2.parent / f"take_{k + 1:02d}.c3d")
        e["trial"] = f"take_{k + 1:02d}.c3d"
    p2.write_text(json.dumps(plan))
    out2 = tmp_path / "RUN2"
    src = import_c3d(d, p2, [], out2, log=lambda *_: None)
    assert [Path(s["trial"]).name for s in src["captures"].values()] == ["take_01.c3d", "take_02.c3d"]
    a = read_json(out / "reconstruction" / f"{caps[0].id}.json")
    b = read_json(out2 / "reconstruction" / f"{caps[0].id}.json")
    assert a["markers"] == b["markers"]
    # the first run folder holds another plan: refused, nothing touched
    before = _snapshot(out)
    with pytest.raises(ValueError, match="already holds a different plan.json"):
        import_c3d(d, p2, [], out, log=lambda *_: None)
    assert _snapshot(out) == before
