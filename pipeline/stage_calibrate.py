"""`prs-mocap calibrate` and `prs-mocap evaluate`.

calibrate: marker observations (RUN/reconstruction, or the exact markers of
RUN/truth/markers behind ``--markers truth``, as the paper's CAD test) plus the
commanded q of the design schedule and the design scene -> parameters.
evaluate: every stage's errors against RUN/truth -> RUN/results/evaluation.json.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from calibration.api import calibrate, evaluate
from calibration.plan import PlanError
from calibration.observations import load_exact_markers, load_reconstruction
from rig.scene import load_scene

from .evaluate import evaluate_run
from .fileio import read_json, write_json
from .jobs import Lab


def calibrate_run(run: Path, method: str, markers: str = "reconstructed") -> Path:
    """Calibrate the manipulator of RUN by ``method``; returns the parameters file."""
    scene = load_scene(run / "scene.toml")
    lab = Lab.from_scene(scene)
    ids = [c.id for c in lab.captures]
    if markers == "reconstructed":
        src = run / "reconstruction"
        files = [src / f"{i}.json" for i in ids if (src / f"{i}.json").exists()]
        if not files:
            raise FileNotFoundError(f"{src}: no reconstructed captures (run `prs-mocap reconstruct {run}` first)")
        obs = load_reconstruction(files)
    elif markers == "truth":
        src = run / "truth" / "markers"
        files = [src / f"{i}.json" for i in ids if (src / f"{i}.json").exists()]
        if not files:
            raise FileNotFoundError(f"{src}: no truth markers (run `prs-mocap render --truth-only` first)")
        obs = load_exact_markers(files)
    else:
        raise ValueError(f"--markers must be 'reconstructed' or 'truth', got '{markers}'")
    seen = set(obs.markers)
    schedule = [c for c in lab.captures if c.id in seen]
    out = run / "results" / f"parameters_{method}.json"
    skipped = run / "results" / f"skipped_{method}.json"
    try:
        params = calibrate(method, obs, schedule, scene)
    except PlanError as e:
        if method != "paper":
            raise
        # the paper's Phases I-III need Phase I and three Phase II sessions: say why it cannot run
        write_json(skipped, {"method": method, "skipped": True,
                             "reason": f"the paper's method cannot use this capture plan: {e}"})
        out.unlink(missing_ok=True)
        print(f"calibrate (paper): skipped: the paper's method cannot use this capture plan: {e}")
        return skipped
    skipped.unlink(missing_ok=True)
    params.setdefault("details", {})["markers"] = markers
    write_json(out, params)
    return out


def evaluate_all(run: Path) -> dict:
    """Stage errors plus each method's parameter errors; writes RUN/results/evaluation.json."""
    ev = evaluate_run(run)
    truth_path = run / "truth" / "parameters.json"
    if truth_path.exists():
        truth = read_json(truth_path, "truth parameters")
        for f in sorted((run / "results").glob("parameters_*.json")):
            method = f.stem.removeprefix("parameters_")
            params = read_json(f, "parameters")
            entry = {"errors": evaluate(params, truth)}
            if "validation" in params:
                entry["validation"] = params["validation"]
            ev.setdefault("calibration", {})[method] = entry
    write_json(run / "results" / "evaluation.json", ev)
    return ev


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="identify the manipulator's parameters")
    p.add_argument("run", type=Path)
    p.add_argument("--method", default="ml", choices=["paper", "ml", "geometric"])
    p.add_argument("--markers", default="reconstructed", choices=["reconstructed", "truth"])

    def _cal(a):
        out = calibrate_run(a.run, a.method, a.markers)
        print(f"wrote {out}")
        return 0

    p.set_defaults(func=_cal)
    e = sub.add_parser("evaluate", help="errors of every stage against RUN/truth")
    e.add_argument("run", type=Path)
    e.add_argument("--json", action="store_true")

    def _ev(a):
        ev = evaluate_all(a.run)
        if a.json:
            print(json.dumps(ev, indent=1))
        else:
            from .tables import format_evaluation
            print(format_evaluation(ev))
        return 0

    e.set_defaults(func=_ev)
