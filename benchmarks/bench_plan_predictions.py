"""Are `prs-mocap plan`'s predictions honest? Predicted SE against achieved ML errors.

For each scene and plan (the scene's own plan and the planned scene written
by `prs-mocap plan --targets default`), the predicted standard errors
(planning/prediction.py, from the camera and sensor model at the design)
are set against the errors the ML fit achieves:

- marker level: the true (as-built) marker centres plus Gaussian noise drawn
  from the modelled per-marker covariance (the same covariances attached, as
  the reconstruction attaches its own), over ``--seeds`` noise seeds; these
  have no camera error, so they are set against the markers-only prediction;
- through the images: for each finished run given with ``--runs`` (its
  RUN/results/parameters_ml.json against RUN/truth), one render per run,
  against the full prediction (with the camera calibration's own term).

Per row: normalised RMS = sqrt(mean over the quantities (A_i, S_i, l_i, r_p,
s_p,i, s_r,i, pose position and orientation) of (achieved / predicted)^2);
an honest prediction gives 0.7-1.4.  The pose error is against the TRUE
poses, in the spherical-joint frame (prs_mocap.calibration.validation.joint_pose_errors),
over the prediction's grid of reachable poses.  Also the table of plans:
captures, images, predicted SE per parameter group (worst of the group),
achieved error.

    .venv/bin/python benchmarks/bench_plan_predictions.py \\
        [--scenes scenes/vandriel2009.toml scenes/planned/vandriel2009_planned.toml ...]
        [--seeds 3] [--runs RUN ...] [--render-seeds SCENE SEED [SEED ...] --work DIR]
        [--json OUT]

Through the images over render and noise seeds: ``--render-seeds SCENE SEED [SEED ...]
--work DIR`` runs the whole chain (`prs-mocap run`) on copies of SCENE with those seeds
(a new rig, lens, L-frame, gluing and sensor noise each) into DIR/seed<k>, skipping a
finished one (resumable), and adds them to ``--runs``.  Each image run also gives
the ML's own normalised errors (RUN/results/evaluation.json: its standard errors
with the cameras' and the view biases' terms against the truth, 31 first-order
parameters).  ~4 min per seed of the default scene on 2 cores.

Measured with ``--render-seeds scenes/vandriel2009.toml 2009 11 12 13 --work DIR --runs
RUN_A RUN_B`` (RUN_A, RUN_B: `prs-mocap run` of the two scenes/planned/ scenes): the
planner 0.59-1.15 per run, 0.89 pooled over 108 errors; the ML's own 0.68-1.01.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from prs_mocap.calibration.api import calibrate, evaluate
from prs_mocap.calibration.observations import from_arrays
from prs_mocap.calibration.validation import geometry_from_parameters, joint_pose_errors
from prs_mocap.planning.marker_precision import design_clearances, marker_covariances
from prs_mocap.planning.prediction import (
    DEFAULT_LIMITS,
    SE_FRACTION,
    Setup,
    expand_targets,
    predict,
)
from prs_mocap.reports.plan_section import quantity_errors
from prs_mocap.rig.as_built import as_built_geometry
from prs_mocap.rig.bodies import body_transforms
from prs_mocap.rig.geometry import Geometry
from prs_mocap.rig.kinematics import UnreachablePose, forward
from prs_mocap.rig.markers import marker_set
from prs_mocap.rig.scene import load_scene
from prs_mocap.rig.schedules import manipulator_captures
from prs_mocap.rig.truth import truth_parameters

GROUPS = {
    "A_1": ["A_1"],
    "A_2,3": ["A_2", "A_3"],
    "S": ["S_1", "S_2", "S_3"],
    "l": ["l_1", "l_2", "l_3"],
    "r_p": ["r_p"],
    "s_p": ["s_p_1", "s_p_2", "s_p_3"],
    "s_r": ["s_r_1", "s_r_2", "s_r_3"],
    "pose_pos": ["pose_position"],
    "pose_ori": ["pose_orientation"],
}


def achieved(
    params: dict, truth: dict, model_geom: Geometry, truth_geom: Geometry, grid: np.ndarray
) -> dict:
    """Achieved error per quantity (mm, deg): distances, |l|, |r_p|, angles, pose RMS over the
    grid."""
    out = quantity_errors(evaluate(params, truth))
    # the prediction's grid is reachable by the design; a build (and so its model) may
    # not reach every one of its poses: those are left out, and counted
    reach = []
    for q in np.asarray(grid, float):
        try:
            forward(model_geom, q)  # inside the workspace and singularity limits
            forward(truth_geom, q)
            reach.append(q)
        except UnreachablePose:
            pass
    out["pose_grid_unreachable"] = len(grid) - len(reach)
    pe = joint_pose_errors(model_geom, truth_geom, np.array(reach))
    out["pose_position"] = pe["position_mm"]["rms"]
    out["pose_orientation"] = pe["orientation_deg"]["rms"]
    return out


def ml_geometry(params: dict, design: Geometry) -> Geometry:
    """The calibrated model's geometry from a parameters_ml dict (its own gauge; kinematics are
    gauge-free)."""
    from dataclasses import replace
    from prs_mocap.rig.geometry import LegGeometry

    m = params["model"]
    legs = tuple(
        LegGeometry(
            rail_origin=np.asarray(m["rail_origin"][i]),
            rail_dir=np.asarray(m["rail_dir"][i]),
            axis_dir=np.asarray(m["axis_dir"][i]),
            leg_length=float(m["leg_length"][i]),
            joint_platform=np.asarray(m["joint_platform"][i]),
            q_offset=float(params["q_offset"][i]),
        )
        for i in range(3)
    )
    return replace(design, legs=legs)


def simulated_observations(scene, setup: Setup, geom: Geometry, caps, rng: np.random.Generator):
    """True marker centres of geom plus noise from the modelled covariance, with that covariance
    attached."""
    ms = marker_set(scene, setup.design)  # glued where the design puts them (as rendered)
    X = np.empty((len(caps), len(ms.labels), 3))
    N = np.empty_like(X)
    for k, c in enumerate(caps):
        T = body_transforms(geom, c.q, forward(geom, c.q, check=False))
        X[k] = ms.world(T)
        for n, (body, nv) in enumerate(zip(ms.bodies, ms.normals)):
            N[k, n] = T[body][:3, :3] @ nv
    # the views the reconstruction drops as hidden, as the prediction drops them (design bodies)
    clear = design_clearances(scene, setup.design, setup.cams, np.array([c.q for c in caps]), X)
    cov, views = marker_covariances(scene, setup.cams, X, N, setup.sigma_sys_px, clear)
    seen = views >= 2
    cov = np.where(seen[..., None, None], cov, np.eye(3))
    L = np.linalg.cholesky(cov)
    Xn = X + np.einsum("cmab,cmb->cma", L, rng.standard_normal(X.shape))
    obs = from_arrays([c.id for c in caps], list(ms.labels), Xn, cov)
    for k, c in enumerate(caps):  # markers fewer than two cameras see are not reconstructed
        for n in np.flatnonzero(~seen[k]):
            obs.markers[c.id].pop(ms.labels[n])
            obs.cov[c.id].pop(ms.labels[n])
    return obs


def render_seeds(scene: Path, seeds: list[int], work: Path) -> list[Path]:
    """Run the chain on copies of ``scene`` with each seed into work/seed<k>; a run with a
    results/evaluation.json is kept as it is (resumable).  Returns the run folders."""
    text = scene.read_text()
    if not re.search(r"^seed\s*=", text, flags=re.M):
        raise SystemExit(f"{scene}: no top-level 'seed = ...' line to vary")
    work.mkdir(parents=True, exist_ok=True)
    runs = []
    for k in seeds:
        run = work / f"seed{k}"
        runs.append(run)
        if (run / "results" / "evaluation.json").exists():
            continue
        sc = work / f"seed{k}.toml"
        sc.write_text(re.sub(r"^seed\s*=.*$", f"seed = {k}", text, count=1, flags=re.M))
        print(f"seed {k}: prs-mocap run {sc} --out {run}", flush=True)
        subprocess.run(
            [sys.executable, "-m", "prs_mocap.cli", "run", str(sc), "--out", str(run)],
            check=True,
            stdout=subprocess.DEVNULL,
            cwd=Path(__file__).resolve().parents[1],
        )
    return runs


def _row(name, n_caps, n_img, pred, ach):
    lim = expand_targets(DEFAULT_LIMITS)
    cells = []
    for g, qs in GROUPS.items():
        p = max(pred[q] for q in qs)
        a = "-" if ach is None else f"{max(ach[q] for q in qs):.4f}"
        cells.append(
            f"{p:.4f}{'*' if any(pred[q] > lim[q] * SE_FRACTION for q in qs) else ' '}/{a}"
        )
    return f"{name:34s} {n_caps:5d} {n_img:6d} " + " ".join(f"{c:>16s}" for c in cells)


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--scenes",
        nargs="*",
        default=[
            "scenes/vandriel2009.toml",
            "scenes/planned/vandriel2009_planned.toml",
            "scenes/as_built.toml",
            "scenes/planned/as_built_planned.toml",
        ],
    )
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--runs", nargs="*", default=[], help="finished image runs (RUN directories)")
    ap.add_argument("--json", help="write the figures here")
    ap.add_argument(
        "--render-seeds",
        nargs="+",
        metavar="SCENE SEED",
        help="run the chain on SCENE with each SEED into --work, and add those runs",
    )
    ap.add_argument("--work", type=Path, help="folder of the --render-seeds runs")
    a = ap.parse_args(argv)
    if a.render_seeds and (a.work is None or len(a.render_seeds) < 2):
        ap.error("--render-seeds needs a scene, at least one seed, and --work")
    return a


def marker_level(path: str, seeds: int) -> tuple[str, tuple, dict]:
    """(table row, normalised-RMS row, figures) of a scene's plan over noise seeds."""
    sc = load_scene(path)
    setup = Setup.from_scene(sc)
    design = setup.design
    geom = as_built_geometry(sc)
    truth = json.loads(json.dumps(truth_parameters(geom)))
    caps = manipulator_captures(sc, design)
    cal = [c for c in caps if c.kind != "validation"]
    pr = predict(setup, caps)
    # the marker-level simulation has no camera error: against the markers-only prediction
    pred = pr.se_markers or pr.se
    grid = setup.pose_grid()
    n_img = (len(caps) + 1) * len(sc.cameras.camera)
    ratios = []
    ach_all = []
    for seed in range(1, seeds + 1):
        obs = simulated_observations(sc, setup, geom, cal, np.random.default_rng(seed))
        params = calibrate("ml", obs, cal, sc)
        ach = achieved(params, truth, ml_geometry(params, design), geom, grid)
        ach_all.append(ach)
        ratios += [ach[q] / pred[q] for q in pred]
    nrms = float(np.sqrt(np.mean(np.square(ratios))))
    mean_ach = {q: float(np.sqrt(np.mean([x[q] ** 2 for x in ach_all]))) for q in pred}
    row = _row(f"{Path(path).stem} (markers, {seeds} seeds)", len(cal), n_img, pred, mean_ach)
    norm = (f"{Path(path).stem}: marker level, {seeds} noise seeds", nrms, len(ratios))
    return (
        row,
        norm,
        {"predicted": pred, "achieved_rms_over_seeds": mean_ach, "normalised_rms": nrms},
    )


def image_run(run: Path) -> tuple[str, tuple, dict, list[float], dict]:
    """(table row, normalised-RMS row, figures, achieved / predicted ratios, the ML's own
    normalised errors or {}) of a finished run."""
    sc = load_scene(run / "scene.toml")
    setup = Setup.from_scene(sc)
    caps = manipulator_captures(sc, setup.design)
    pred = predict(setup, caps).se
    params = json.loads((run / "results" / "parameters_ml.json").read_text())
    truth = json.loads((run / "truth" / "parameters.json").read_text())
    # the truth in the world (L-frame) frame the ML model is in: not the base frame when
    # the L-frame was laid by hand (as_built)
    geom = geometry_from_parameters(truth, setup.design)
    ach = achieved(params, truth, ml_geometry(params, setup.design), geom, setup.pose_grid())
    ratios = [ach[q] / pred[q] for q in pred]
    nrms = float(np.sqrt(np.mean(np.square(ratios))))
    n_img = (len(caps) + 1) * len(sc.cameras.camera)
    n_cal = sum(c.kind != "validation" for c in caps)
    row = _row(f"{run.name} (images)", n_cal, n_img, pred, ach)
    lim = expand_targets(DEFAULT_LIMITS)
    dump = {
        "predicted": pred,
        "achieved": ach,
        "normalised_rms": nrms,
        "within_limit": {q: ach[q] <= lim[q] for q in pred},
    }
    ev = json.loads((run / "results" / "evaluation.json").read_text())["calibration"]["ml"]
    ne = ev.get("normalised_error") or {}
    if ne:
        dump["ml_normalised_rms"] = ne["rms"]
    return row, (f"{run.name}: through the images", nrms, len(ratios)), dump, ratios, ne


def print_plans(table: list[str]) -> None:
    print(
        "Plans: predicted SE / achieved error, worst of each group (mm; deg for s_p, s_r, "
        "pose_ori); * predicted SE above a third of the limit"
    )
    hdr = f"{'plan':34s} {'caps':>5s} {'images':>6s} " + " ".join(f"{g:>16s}" for g in GROUPS)
    print(hdr)
    print("-" * len(hdr))
    lim = expand_targets(DEFAULT_LIMITS)
    print(
        f"{'limit':34s} {'':5s} {'':6s} "
        + " ".join(f"{max(lim[q] for q in qs):>16.4f}" for qs in GROUPS.values())
    )
    for r in table:
        print(r)


def print_normalised(
    title: str, rows: list[tuple[str, float, int]], pooled: tuple[int, list[float]] | None
) -> None:
    """Rows of normalised RMS; with pooled = (runs, their ratios) also the pooled figure."""
    print(title)
    if pooled is not None:
        rows = rows + [
            (
                f"{pooled[0]} image runs pooled",
                float(np.sqrt(np.mean(np.square(pooled[1])))),
                len(pooled[1]),
            )
        ]
    for name, v, n in rows:
        print(f"  {name:60s} {v:.3f}  ({n} errors)")


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    t0 = time.time()
    if a.render_seeds:
        seeds = [int(v) for v in a.render_seeds[1:]]
        a.runs = list(a.runs) + [
            str(p) for p in render_seeds(Path(a.render_seeds[0]), seeds, a.work)
        ]
    table, norm_rows, dump = [], [], {}
    for path in a.scenes:
        row, norm, dump[path] = marker_level(path, a.seeds)
        table.append(row)
        norm_rows.append(norm)
    pooled: list[float] = []
    own: list[tuple[str, float, int]] = []
    own_pooled: list[float] = []
    for run in a.runs:
        row, norm, dump[str(run)], ratios, ne = image_run(Path(run))
        table.append(row)
        norm_rows.append(norm)
        pooled += ratios
        if ne:
            name = f"{Path(run).name}: the ML's own SEs (worst {ne['worst']} {ne['max_abs']:.2f})"
            own.append((name, ne["rms"], ne["n"]))
            own_pooled += [float(v) for v in ne["per_parameter"].values()]
    print_plans(table)
    print_normalised(
        "\nNormalised RMS of achieved / predicted (honest: 0.7-1.4)",
        norm_rows,
        (len(a.runs), pooled) if len(a.runs) > 1 else None,
    )
    if own:
        print_normalised(
            "\nThe ML's own standard errors against the truth (honest: 0.7-1.4)",
            own,
            (len(own), own_pooled) if len(own) > 1 else None,
        )
    print(f"({time.time() - t0:.0f} s)")
    if a.json:
        Path(a.json).write_text(json.dumps(dump, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
