"""`prs-mocap plan SCENE`: predict a capture plan's accuracy, or design one that meets targets.

Without --out: the predicted standard error (Cramer-Rao bound) of every ML
kinematic parameter and of the pose over the workspace for the scene's plan,
at the marker precision the scene's cameras and sensor give
(planning/marker_precision.py), the observability indices and the weakest
directions.  With --targets and --out: a plan meeting every target with the
fewest captures (planning/design.py), written as a normal scene TOML
(an explicit [[schedule.capture]] list and the chosen leg marker count) that
`prs-mocap run` takes unchanged.  It reads only the scene's design (no
tolerance draws).  Units: mm, deg.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np

from prs_mocap.common.atomic import write_text_atomic
from prs_mocap.common.errors import MissingFileError, UsageError
from prs_mocap.common.io import tomllib
from prs_mocap.planning.design import DesignResult, design, validation_captures
from prs_mocap.planning.prediction import (
    DEFAULT_LIMITS,
    SE_FRACTION,
    UNITS,
    Prediction,
    Setup,
    expand_targets,
    predict,
)
from prs_mocap.planning.reach import (
    DEFAULT_BUILDS,
    LOWER95_TARGET,
    SHARE_TARGET,
    RepairedPlan,
    format_proposals,
    format_reach,
    meets_reach_target,
    min_target_builds,
    propose,
    reach_over_spec,
    repair_plan,
)
from prs_mocap.rig.geometry import design_geometry
from prs_mocap.rig.scene import Scene, load_scene, parse_scene
from prs_mocap.rig.scene_edit import edit_scene_text
from prs_mocap.rig.schedules import Capture, manipulator_captures

PLANNED_VALIDATION = 10  # validation poses of a planned scene (pose error over the workspace)


def load_targets(spec: str) -> dict[str, float]:
    """'default' or a TOML / JSON file of {quantity or group: achieved-error limit} (mm, deg)."""
    if spec == "default":
        return dict(DEFAULT_LIMITS)
    p = Path(spec)
    try:
        text = p.read_text()
    except OSError as e:
        raise MissingFileError(f"{p}: cannot read targets file: {e.strerror}") from None
    try:
        data = json.loads(text) if p.suffix == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as e:
        raise UsageError(
            f"{p}: not valid {'JSON' if p.suffix == '.json' else 'TOML'}: {e}"
        ) from None
    data = data.get("targets", data)
    try:
        expand_targets(data)
    except ValueError as e:
        raise UsageError(f"{p}: {e}") from None
    return data


def format_prediction(pred: Prediction, limits: dict[str, float] | None = None) -> str:
    lim = expand_targets(limits or DEFAULT_LIMITS)
    lines = [
        f"plan: {pred.n_captures} calibration captures; modelled marker noise "
        f"{pred.marker_sigma_mm:.4f} mm per coordinate (RMS), "
        f"{pred.marker_views:.1f} cameras per marker, "
        f"{100 * pred.unseen_fraction:.1f} % of markers in fewer than 2 views",
        f"{'parameter':18s} {'predicted SE':>13s} {'SE target':>10s} {'limit':>8s}  met",
        "-" * 58,
    ]
    for q, se in pred.se.items():
        t = lim.get(q)
        tt = (
            f"{t * SE_FRACTION:10.4f} {t:8.3f}  {'yes' if se <= t * SE_FRACTION else 'NO'}"
            if t
            else ""
        )
        lines.append(f"{q:18s} {se:9.4f} {UNITS[q]:3s} {tt}")
    o = pred.observability
    lines += [
        "",
        f"observability (column-scaled Jacobian, {o['n_parameters']} free parameters, "
        f"{o['n_observations']} observations): condition {o['condition']:.4g}, "
        f"O1 {o['O1']:.4g}, O3 {o['O3']:.4g}",
        "weakest directions (right singular vectors of the smallest singular values):",
    ]
    for w in pred.weak:
        comp = ", ".join(f"{p['component']:+.2f} {p['name']}" for p in w["parameters"])
        lines.append(f"  sigma/sigma_max {w['relative_singular_value']:.3g}: {comp}")
    weak = [q for q, se in pred.se.items() if q in lim and se > lim[q] * SE_FRACTION]
    if weak:
        lines.append(
            "weakly identified (predicted SE above a third of the limit): " + ", ".join(weak)
        )
    return "\n".join(lines)


def planned_scene_text(scene_path: str, res: DesignResult, captures: list[Capture]) -> str:
    """The scene file with its [schedule] replaced by the planned capture list (calibration
    and validation captures), [markers] leg and [wand] frames set (comments and layout kept)."""
    text = Path(scene_path).read_text()
    planned = "planned (prs-mocap plan)"
    values: dict = {"markers.leg": res.leg_markers}
    notes = {"markers.leg": planned, "wand.frames": planned}
    name = tomllib.loads(text).get("name")
    if name is not None:
        values["name"] = f"{name}_planned"
    if res.wand_frames:
        values["wand.frames"] = res.wand_frames
    kinds = Counter(c.kind for c in captures)
    n_cal = len(captures) - kinds["validation"]
    notes["schedule"] = (
        f"planned by `prs-mocap plan`: {n_cal} calibration captures "
        f"({n_cal - kinds['general']} paper-style core, {kinds['general']} general poses), "
        f"{kinds['validation']} validation poses, "
        f"{res.leg_markers} leg markers, {res.wand_frames} wand frames;\n"
        "predicted SE / target: "
        + ", ".join(f"{q} {res.se[q] / res.targets[q]:.2f}" for q in res.se)
    )
    # q to 0.1 um, as printed before: the planned poses are these decimals
    capture = [
        {"id": c.id, "kind": c.kind, "q_mm": [float(f"{v:.4f}") for v in c.q]} for c in captures
    ]
    values["schedule"] = {"capture": capture}
    return edit_scene_text(text, scene_path, values, notes=notes, drop=("schedule",))


def _reachable_plan(
    scene: Scene, res: DesignResult, validation: int, builds: int
) -> tuple[list[Capture], RepairedPlan | None]:
    """The designed captures and validation poses, each moved towards home until every one
    of ``builds`` builds of the spec reaches it (none when builds is 0); refuses a plan that
    fewer than SHARE_TARGET of the builds reach."""
    design_geom = design_geometry(scene)
    captures = res.captures + validation_captures(scene, design_geom, validation)
    if not builds:
        return captures, None
    mask = Capture("mask", "mask", np.full(3, design_geom.q_home))
    rep = repair_plan(scene, [mask] + captures, builds)
    reach = rep.reach
    if not meets_reach_target(reach):
        worst = "; ".join(
            f"{f.capture} missed by {f.builds} builds ({', '.join(f.reasons)})"
            for f in reach.failing[:3]
        )
        raise UsageError(
            f"plan: {scene.path}: {reach.reached}/{reach.builds} builds of the tolerance spec "
            f"reach the plan ({100 * reach.share:.1f} %, lower 95 % bound "
            f"{100 * reach.lower95:.1f} %; the plan needs {100 * SHARE_TARGET:g} % and "
            f"{100 * LOWER95_TARGET:g} %), and no pose towards home that all reach: {worst}"
        )
    return rep.captures[1:], rep


def _design_summary(a, res: DesignResult, pred: Prediction, rep: RepairedPlan | None) -> dict:
    out = {
        "scene": a.scene,
        "out": a.out,
        "met": res.met,
        "unmet": res.unmet,
        "captures": len(res.captures),
        "leg_markers": res.leg_markers,
        "needed_captures": res.needed_captures,
        "max_captures": a.max_captures,
        "wand_frames": res.wand_frames,
        "camera_share_of_target_variance": res.camera_share,
        "view_bias_fraction_of_shared_variance": res.bias_fraction,
        "targets_se": res.targets,
        "leg_marker_options": res.options,
        "prediction": pred.to_json(),
    }
    if rep is not None:
        out["reach"] = rep.reach.to_dict() | {
            "moved": [p.to_dict() for p in rep.moved],
            "designed": rep.first.to_dict(),
        }
    return out


def _design(a: argparse.Namespace) -> int:
    scene = load_scene(a.scene)
    limits = load_targets(a.targets)
    if a.max_captures < 12:
        raise UsageError(
            f"--max-captures must be >= 12 (the paper-style core), got {a.max_captures}"
        )
    if 0 < a.builds < min_target_builds():
        raise UsageError(
            f"--builds {a.builds} is too few to show that {100 * LOWER95_TARGET:g} % of the "
            f"builds reach a plan (lower 95 % bound): --targets needs at least "
            f"{min_target_builds()}, or 0 to skip the reach"
        )
    res = design(scene, limits, a.max_captures)
    n_val = max(PLANNED_VALIDATION, scene.schedule.validation_captures)
    captures, rep = _reachable_plan(scene, res, n_val, a.builds)
    text = planned_scene_text(a.scene, res, captures)
    out = Path(a.out)
    planned = parse_scene(text, str(out))  # the scene to write must load and plan the captures
    pred = predict(
        Setup.from_scene(planned), manipulator_captures(planned, design_geometry(planned))
    )
    write_text_atomic(out, text)
    if a.json:
        print(json.dumps(_design_summary(a, res, pred, rep), indent=1))
        return 0
    print(format_prediction(pred, limits))
    print()
    _print_design(a, scene, res, out)
    if rep is not None:
        f = rep.first
        print(
            f"the designed plan: {f.reached}/{f.builds} builds reach every pose "
            f"({100 * f.share:.1f} %); {len(rep.moved)} poses moved"
        )
        print(format_reach(rep.reach))
        if rep.moved:
            print(format_proposals(rep.moved, rep.reach.builds, "moved to the nearest pose"))
    return 0


def _print_design(a: argparse.Namespace, scene: Scene, res: DesignResult, out: Path) -> None:
    opts = "; ".join(
        f"{k} leg markers: {v.get('captures', '-')} captures"
        f"{'' if v.get('met') else ' (targets not met)'}"
        for k, v in res.options.items()
    )
    print(f"leg marker options: {opts}")
    if res.met:
        print(
            f"wrote {out}: {len(res.captures)} calibration captures, "
            f"{res.leg_markers} leg markers; every target met "
            f"(predicted SE <= {SE_FRACTION:.3g} x limit)"
        )
    else:
        cam = sorted(q for q in res.unmet if res.camera_share.get(q, 0.0) > 1.0)
        rest = [q for q in res.unmet if q not in cam]
        if rest:
            print(
                f"targets NOT met within {a.max_captures} captures: {', '.join(rest)}; "
                f"wrote the best plan within the budget to {out}; "
                f"about {res.needed_captures} captures would be needed "
                f"(1/sqrt(N) scaling of the worst ratio)"
            )
        else:
            print(
                f"wrote {out}: {len(res.captures)} calibration captures, "
                f"{res.leg_markers} leg markers; every target the captures can meet is met"
            )
        if cam:
            parts = ", ".join(
                f"{q} (cameras {100 * (1 - res.bias_fraction.get(q, 0.0)):.0f} %, view biases "
                f"{100 * res.bias_fraction.get(q, 0.0):.0f} %)"
                for q in cam
            )
            print(
                f"limited by what every capture shares (that part alone is above the target, "
                f"or leaves the captures too little room, with {res.wand_frames} wand frames): "
                f"{parts}; more captures cannot meet these; a longer wand wave lowers the "
                f"cameras' part, more markers on the bodies or more cameras on them the view "
                f"biases' part (ReconConfig.view_bias_px)"
            )
    print(f"wand wave: {res.wand_frames} frames (the scene had {scene.wand.frames})")


def _cmd(a: argparse.Namespace) -> int:
    if a.out or a.targets:
        if not (a.out and a.targets):
            raise UsageError("plan: --targets and --out go together (design a plan and write it)")
        return _design(a)
    scene = load_scene(a.scene)
    pred = predict(Setup.from_scene(scene), manipulator_captures(scene, design_geometry(scene)))
    reach = reach_over_spec(scene, a.builds) if a.builds else None
    props = propose(scene, reach) if reach is not None and reach.failing else []
    if a.json:
        out = pred.to_json()
        out["limits"] = expand_targets(DEFAULT_LIMITS)
        out["se_fraction"] = SE_FRACTION
        if reach is not None:
            out["reach"] = reach.to_dict() | {"proposals": [p.to_dict() for p in props]}
        print(json.dumps(out, indent=1))
    else:
        print(format_prediction(pred))
        if reach is not None:
            print()
            print(format_reach(reach))
            if props:
                print(format_proposals(props, reach.builds))
    return 0


def _builds(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0:
        raise argparse.ArgumentTypeError(f"--builds must be a whole number >= 0, got {text!r}")
    return n


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plan", help="predict the accuracy of SCENE's capture plan, or design one (--targets --out)"
    )
    p.add_argument("scene")
    p.add_argument("--json", action="store_true")
    p.add_argument(
        "--targets", help="'default' or a TOML/JSON file of achieved-error limits (mm, deg)"
    )
    p.add_argument("--out", help="planned scene TOML to write")
    p.add_argument("--max-captures", type=int, default=200, help="capture budget (default 200)")
    p.add_argument(
        "--builds",
        type=_builds,
        default=DEFAULT_BUILDS,
        help=f"builds drawn from the scene's tolerances for the plan's reach "
        f"(default {DEFAULT_BUILDS}; 0 skips it)",
    )
    p.set_defaults(func=_cmd)
