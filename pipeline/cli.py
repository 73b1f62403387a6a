"""The ``prs-mocap`` command: one sub-command per stage (DESIGN.md, "The command")."""
from __future__ import annotations

import argparse
import json
import sys

from rig.kinematics import UnreachablePose
from rig.scene import SceneError, load_scene


def _cmd_truth(a: argparse.Namespace) -> int:
    from rig.geometry import as_built_geometry
    from rig.truth import truth_parameters

    params = truth_parameters(as_built_geometry(load_scene(a.scene)))
    if a.json:
        print(json.dumps(params, indent=1))
    else:
        from .tables import format_parameters
        print(format_parameters(params))
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="prs-mocap", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("truth", help="truth parameters of SCENE's as-built manipulator")
    t.add_argument("scene")
    t.add_argument("--json", action="store_true")
    t.set_defaults(func=_cmd_truth)
    for register in _extra_commands:
        register(sub)
    return ap


def _extra():
    from . import (report, stage_calibrate, stage_calibrate_cameras, stage_plan, stage_reconstruct, stage_render,
                   stage_run)
    return [stage_render.register, stage_reconstruct.register, stage_calibrate.register,
            stage_calibrate_cameras.register, report.register, stage_run.register, stage_plan.register]


# stages register their sub-commands here (render, reconstruct, calibrate, ...)
_extra_commands: list = _extra()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (SceneError, UnreachablePose, FileNotFoundError, ValueError, RuntimeError) as e:
        print(f"prs-mocap {args.cmd}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
