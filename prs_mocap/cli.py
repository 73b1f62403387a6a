"""The ``prs-mocap`` command: one sub-command per stage (docs/architecture.md, "The command")."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys

from prs_mocap.common.blas import pin_blas_threads

pin_blas_threads()  # before numpy loads (prs_mocap.common.blas says why)

from prs_mocap.common.errors import MocapError, RenderInterrupted  # noqa: E402
from prs_mocap.rig.scene import load_scene  # noqa: E402


def _cmd_truth(a: argparse.Namespace) -> int:
    from prs_mocap.rig.as_built import as_built_geometry
    from prs_mocap.rig.calibration_objects import world_from_base
    from prs_mocap.rig.truth import truth_parameters

    scene = load_scene(a.scene)
    params = truth_parameters(
        as_built_geometry(scene), world_from_base(scene)
    )  # in the L-frame's world frame
    if a.json:
        print(json.dumps(params, indent=1))
    else:
        from prs_mocap.reports.tables import format_parameters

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
    from prs_mocap.formats import c3d_import
    from prs_mocap.reports import evaluation, run_report
    from prs_mocap.stages import calibrate, calibrate_cameras, plan, reconstruct, render, run
    from prs_mocap.studies import study

    return [
        render.register,
        reconstruct.register,
        calibrate.register,
        evaluation.register,
        calibrate_cameras.register,
        run_report.register,
        run.register,
        c3d_import.register,
        study.register,
        plan.register,
    ]


# stages register their sub-commands here (render, reconstruct, calibrate, ...)
_extra_commands: list = _extra()


def _sigterm(signum, _frame):
    raise SystemExit(128 + signum)  # unwinds: finally blocks and worker pools clean up


def main(argv: list[str] | None = None) -> int:
    """Exit 0 ok; 2 a domain error (MocapError: one line naming the file, key or
    capture); 128 + signal when stopped by SIGINT/SIGTERM.  Any other exception
    is a bug and keeps its traceback."""
    args = build_parser().parse_args(argv)
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _sigterm)
    try:
        return args.func(args)
    except RenderInterrupted as e:
        print(f"prs-mocap {args.cmd}: {e}", file=sys.stderr)
        return 128 + e.signum
    except MocapError as e:
        print(f"prs-mocap {args.cmd}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"prs-mocap {args.cmd}: interrupted; rerun the same command to resume", file=sys.stderr
        )
        return 128 + signal.SIGINT
    except BrokenPipeError:
        # the reader of stdout went away (`prs-mocap truth SCENE | head`): stop quietly, as
        # a shell tool does; stdout goes to /dev/null so that the exit flush cannot fail again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 128 + signal.SIGPIPE


if __name__ == "__main__":
    sys.exit(main())
