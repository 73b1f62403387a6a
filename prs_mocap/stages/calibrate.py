"""`prs-mocap calibrate`: marker observations -> the manipulator's parameters.

calibrate: marker observations (RUN/reconstruction, or the exact markers of
RUN/truth/markers behind ``--markers truth``, as the paper's CAD test) plus the
commanded q of RUN/plan.json and the design of RUN/design.toml -> parameters.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from prs_mocap.calibration.api import calibrate
from prs_mocap.calibration.camera_term import CameraTerm
from prs_mocap.calibration.observations import load_exact_markers, load_reconstruction
from prs_mocap.calibration.plan_checks import PlanError
from prs_mocap.common.errors import MissingFileError, RunFileError, UsageError
from prs_mocap.common.io import read_json, write_json
from prs_mocap.common.rundir import RunDir
from prs_mocap.cameras.model import load_cameras
from prs_mocap.cameras.covariance_file import CameraCovariance
from prs_mocap.reconstruction.capture import ReconConfig
from prs_mocap.rig.design import load_run_design


def reconstruction_cameras(run: Path) -> str:
    """Which cameras RUN/reconstruction was made with ('estimated' or 'truth'), from its stamp."""
    stamp = RunDir(run).cameras_used
    if not stamp.exists():
        raise MissingFileError(f"{stamp}: not found (run `prs-mocap reconstruct {run}` first)")
    return str(read_json(stamp, "reconstruction camera stamp").get("cameras"))


def camera_term(run: Path, used: str, obs) -> tuple[CameraTerm | None, str]:
    """The estimated cameras and their covariance when the markers were triangulated
    with them and carry their views; else None.  Returns (term, what was done)."""
    rd = RunDir(run)
    if used != "estimated":
        return None, f"none: reconstructed with the {used} cameras (taken as exact)"
    if obs.views is None:
        return None, "none: the reconstruction files carry no views (made before the camera term)"
    if not rd.camera_covariance.exists():
        return None, f"none: {rd.camera_covariance} not found"
    cov = CameraCovariance.load(rd.camera_covariance)
    try:
        bias = ReconConfig().view_bias_px
        return (
            CameraTerm(load_cameras(rd.estimated_cameras), cov, view_bias_px=bias),
            f"{rd.camera_covariance.name} ({cov.frame} frame), view bias {bias:g} px",
        )
    except ValueError as e:
        raise RunFileError(f"{rd.camera_covariance}: {e}") from None


def calibrate_run(
    run: Path, method: str, markers: str = "reconstructed", cameras: str = "estimated"
) -> Path:
    """Calibrate the manipulator of RUN by ``method``; returns the parameters file.

    Reconstructions made with other cameras than ``cameras`` are refused: the
    truth cameras only behind an explicit ``cameras="truth"``."""
    design = load_run_design(run)
    rd = RunDir(run)
    ids = [c.id for c in design.captures]
    inputs = {"markers": markers}
    if markers == "reconstructed":
        src = rd.reconstruction
        files = [p for p in map(rd.reconstructed, ids) if p.exists()]
        if not files:
            raise MissingFileError(
                f"{src}: no reconstructed captures (run `prs-mocap reconstruct {run}` first)"
            )
        used = reconstruction_cameras(run)
        if used != cameras:
            raise UsageError(
                f"{src} was reconstructed with the {used} cameras; calibrate accepts it only with "
                f"`--cameras {used}` (default: estimated)"
            )
        inputs["cameras"] = used
        obs = load_reconstruction(files)
        term, why = camera_term(run, used, obs)
        inputs["camera_term"] = why
    elif markers == "truth":
        files = [p for p in map(rd.truth_markers, ids) if p.exists()]
        if not files:
            raise MissingFileError(
                f"{rd.truth_markers_dir}: no truth markers "
                f"(run `prs-mocap render --truth-only` first)"
            )
        obs = load_exact_markers(files)
        term = None
    else:
        raise UsageError(f"--markers must be 'reconstructed' or 'truth', got '{markers}'")
    seen = set(obs.markers)
    schedule = [c for c in design.captures if c.id in seen]
    out, skipped = rd.parameters(method), rd.skipped(method)
    try:
        params = calibrate(
            method, obs, schedule, design, camera_term=term if method == "ml" else None
        )
    except PlanError as e:
        if method != "paper":
            raise
        # the paper's Phases I-III need Phase I and three Phase II sessions: say why it cannot run
        write_json(
            skipped,
            {
                "method": method,
                "skipped": True,
                "reason": f"the paper's method cannot use this capture plan: {e}",
            },
        )
        out.unlink(missing_ok=True)
        print(f"calibrate (paper): skipped: the paper's method cannot use this capture plan: {e}")
        return skipped
    skipped.unlink(missing_ok=True)
    params.setdefault("details", {}).update(inputs)
    write_json(out, params)
    return out


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="identify the manipulator's parameters")
    p.add_argument("run", type=Path)
    p.add_argument("--method", default="ml", choices=["paper", "ml", "geometric"])
    p.add_argument("--markers", default="reconstructed", choices=["reconstructed", "truth"])
    p.add_argument(
        "--cameras",
        default="estimated",
        choices=["estimated", "truth"],
        help="the cameras the reconstruction must have been made with",
    )

    def _cal(a):
        out = calibrate_run(a.run, a.method, a.markers, a.cameras)
        print(f"wrote {out}")
        return 0

    p.set_defaults(func=_cal)
