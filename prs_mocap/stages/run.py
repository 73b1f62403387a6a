"""`prs-mocap run SCENE --out RUN` and `prs-mocap analyse RUN`, resumable.

run: render (masking capture, Phase I, Phase II, validation; wand wave and
L-frame), then the analysis.  analyse (the analysis side alone, from
RUN/renders, RUN/design.toml and RUN/plan.json): calibrate the cameras,
reconstruct, calibrate the manipulator by the paper's method and by ML,
evaluate (only when RUN/truth exists), report, export (C3D, per-trial C3D,
aniposelib TOML).  Each stage leaves a marker in RUN/.stages/ when it completes,
so a rerun after a kill skips finished stages; within a stage, renders and
reconstructions already on disk are skipped too.  Stage wall times go to
RUN/results/timings.json.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from prs_mocap.common.atomic import write_text_atomic
from prs_mocap.common.errors import MissingFileError
from prs_mocap.common.io import read_json, write_json
from prs_mocap.common.rundir import RunDir

from prs_mocap.reports.paper_table import TABLE1
from prs_mocap.reports.tables import format_grid, table1_comparison


ANALYSIS_INPUTS = ("renders", "design.toml", "plan.json")


def _render_stages(
    scene_path: str, run: Path, blender: str | None, samples: int | None
) -> list[tuple]:
    from prs_mocap.lab import calibration_jobs as calib_jobs
    from prs_mocap.stages import render as stage_render

    return [
        (
            "render manipulator",
            lambda: stage_render.render(scene_path, run, blender=blender, samples=samples),
        ),
        (
            "render wand and L-frame",
            lambda: calib_jobs.render_calibration(
                scene_path, run, blender=blender, samples=samples
            ),
        ),
    ]


def _analysis_stages(run: Path) -> list[tuple]:
    """The analysis side: reads only RUN/renders, design.toml, plan.json and its own outputs;
    evaluates only when RUN/truth exists."""
    from prs_mocap.formats import exports
    from prs_mocap.reports import evaluation as evaluate
    from prs_mocap.reports import run_report as report
    from prs_mocap.stages import calibrate as stage_kinematic_calibration
    from prs_mocap.stages import calibrate_cameras as stage_camera_calibration
    from prs_mocap.stages import reconstruct as stage_reconstruct
    from prs_mocap.rig.design import load_run_design

    def export():
        design = load_run_design(run)
        return exports.export_run(run, [c.id for c in design.captures], design.scene.sensor.rate_hz)

    def evaluate_if_truth():
        if RunDir(run).truth.is_dir():
            return evaluate.evaluate_all(run)
        print("    no RUN/truth: nothing to evaluate against", flush=True)

    return [
        ("calibrate cameras", lambda: stage_camera_calibration.calibrate_run(run)),
        ("reconstruct", lambda: stage_reconstruct.reconstruct_run(run, "estimated")),
        ("calibrate (paper)", lambda: stage_kinematic_calibration.calibrate_run(run, "paper")),
        ("calibrate (ml)", lambda: stage_kinematic_calibration.calibrate_run(run, "ml")),
        ("evaluate", evaluate_if_truth),
        ("report", lambda: report.build_report(run)),
        ("export", export),
    ]


def check_analysis_inputs(run: Path) -> None:
    """Stop with a clear message when one of the analysis side's inputs is missing."""
    missing = [n for n in ANALYSIS_INPUTS if not (run / n).exists()]
    if missing:
        raise MissingFileError(
            f"{run}: missing {', '.join(missing)} (the analysis reads only "
            f"{', '.join(ANALYSIS_INPUTS)}; `prs-mocap render` writes them)"
        )


def run_stages(run: Path, stages: list[tuple]) -> dict:
    """Run every stage not yet done (marks in RUN/.stages); returns {stage: seconds} of the run."""
    marks = RunDir(run).stages
    marks.mkdir(parents=True, exist_ok=True)
    timings_path = RunDir(run).timings
    timings = read_json(timings_path) if timings_path.exists() else {}
    t_all = time.monotonic()
    for k, (name, fn) in enumerate(stages, start=1):
        mark = RunDir(run).stage_mark(name)
        bar = "#" * k + "." * (len(stages) - k)
        if mark.exists():
            print(f"[{bar}] {k}/{len(stages)} {name}: done already", flush=True)
            continue
        print(f"[{bar}] {k}/{len(stages)} {name} ...", flush=True)
        t0 = time.monotonic()
        fn()
        timings[name] = round(time.monotonic() - t0, 2)
        write_json(timings_path, timings)
        write_text_atomic(mark, "done\n")
        print(f"    {name}: {timings[name]:.1f} s", flush=True)
    print(f"run finished in {time.monotonic() - t_all:.1f} s (stage times in {timings_path})")
    return timings


def analyse(run: Path) -> dict:
    """`prs-mocap analyse RUN`: the analysis side only."""
    check_analysis_inputs(run)
    return run_stages(run, _analysis_stages(run))


def run_all(
    scene_path: str, run: Path, blender: str | None = None, samples: int | None = None
) -> dict:
    """render + analyse + evaluate + report, every stage not yet done; returns {stage: seconds}."""
    from prs_mocap.stages.render import prepare_run

    prepare_run(scene_path, run)
    return run_stages(
        run, _render_stages(scene_path, run, blender, samples) + _analysis_stages(run)
    )


def summary(run: Path) -> str:
    """The Table-1 comparison and the headline figures of a finished run."""
    rd = RunDir(run)
    lines = []
    truth_p = RunDir(run).truth_parameters
    methods = {m: read_json(rd.parameters(m)) for m in ("paper", "ml") if rd.parameters(m).exists()}
    if truth_p.exists() and methods:
        lines.append(format_grid(table1_comparison(TABLE1, read_json(truth_p), methods)))
    ev_p = RunDir(run).evaluation
    if ev_p.exists():
        from prs_mocap.reports.tables import format_evaluation

        lines += ["", format_evaluation(read_json(ev_p))]
    lines.append(f"\nreport: {rd.report_html}")
    return "\n".join(lines)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="the whole chain on SCENE into RUN (resumable)")
    p.add_argument("scene")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--blender", help="render with this Blender binary instead of the bpy module")
    p.add_argument("--samples", type=int, help="Cycles samples (default: the scene's)")

    def _run(a):
        run_all(a.scene, a.out, a.blender, a.samples)
        print(summary(a.out))
        return 0

    p.set_defaults(func=_run)

    a = sub.add_parser(
        "analyse", help="the analysis side only: from RUN/renders, design.toml, plan.json"
    )
    a.add_argument("run", type=Path)

    def _analyse(args):
        analyse(args.run)
        print(summary(args.run))
        return 0

    a.set_defaults(func=_analyse)
