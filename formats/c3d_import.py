"""`prs-mocap import-c3d design.toml plan.json TRIALS... --out RUN`: real captures in.

A real lab captures the plan on its own rig; its mocap system (Vicon,
OptiTrack, Qualisys) exports one C3D trial per static capture.  This command
turns those trials into the run folder the analysis side reads:

- RUN/design.toml, RUN/plan.json: copies of the inputs;
- RUN/reconstruction/<capture>.json, in the schema of `prs-mocap reconstruct`
  (docs/user-guide.md): per marker the mean over the static frames that see it, the
  covariance of that mean (frame scatter / n, plus an error common to the
  frames whose shape is pooled over the trial's markers, plus a settable
  floor; reconstruction/trials.py), ``n_views`` and ``rms_px`` None (a trial
  has no per-view record);
- RUN/reconstruction/source.json: where each capture came from (file, sha256,
  frames, rate, units, subject prefix, markers dropped or missing) and the
  settings; RUN/reconstruction/cameras_used.json says the cameras are
  "estimated" (the mocap system's own calibration, not a truth) with source "c3d".

Which trial belongs to which capture: a plan entry may name its file with a
``"trial"`` key (a file name, matched against the TRIALS given, else a path
relative to the plan's folder); otherwise the trial is ``<capture id>.c3d``
among TRIALS.  A TRIALS argument may be a folder (its *.c3d files).  Every
capture of the plan needs its trial.

Labels: the part after the last ':' (the subject prefix, ``PRS:leg1.2``) must be
one of the design's marker labels; any order.  Vicon's unlabelled trajectories
(``*12``) go to "unlabelled".  Gaps (residual < 0, exact zeros, NaN) are left out
of each marker's mean; a marker seen in too few frames is dropped and reported.

World frame: the mocap system's (its L-frame or wand origin), as it is for the
image route; the calibration estimates every parameter in that frame.

All trials are read and checked before anything is written, and every file is
written atomically, so a bad trial leaves RUN as it was.
"""

from __future__ import annotations

import argparse
import hashlib
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from prs_mocap.common.atomic import write_bytes_atomic
from prs_mocap.common.errors import MissingFileError, RunFileError
from prs_mocap.reconstruction.trials import COMMON_SHAPES, Trial, TrialConfig, summarise

from .c3d_trials import C3DTrial, read_trial
from prs_mocap.common.io import read_json, write_json

SOURCE = "c3d"
WORLD_FRAME = (
    "the mocap system's world frame (its L-frame / wand origin), not the manipulator base frame"
)


@dataclass
class PlannedCapture:
    """A capture of the plan: id, kind, commanded q (mm) and the trial file name it expects."""

    id: str
    kind: str
    q_mm: list[float]
    trial: str
    named: bool  # the plan entry names its trial ("trial" key)


def read_plan_captures(plan_path: Path) -> list[PlannedCapture]:
    """The captures of a plan.json
    ({"version": 1, "captures": [{"id", "kind", "q_mm", ["trial"]}, ...]})."""
    plan = read_json(plan_path, "plan")
    caps = plan.get("captures") if isinstance(plan, dict) else None
    if not isinstance(caps, list) or not caps:
        raise RunFileError(f"{plan_path}: expected {{'captures': [...]}} with at least one capture")
    out, seen = [], set()
    for k, e in enumerate(caps):
        where = f"{plan_path}: captures[{k}]"
        if not isinstance(e, dict) or not isinstance(e.get("id"), str):
            raise RunFileError(f"{where}: expected an object with a string 'id'")
        if e["id"] in seen:
            raise RunFileError(f"{where}: capture id {e['id']!r} repeated")
        seen.add(e["id"])
        trial = e.get("trial", f"{e['id']}.c3d")
        if not isinstance(trial, str) or not trial:
            raise RunFileError(f"{where} ({e['id']}): 'trial' must be a file name")
        out.append(
            PlannedCapture(
                e["id"], str(e.get("kind", "")), list(e.get("q_mm", [])), trial, "trial" in e
            )
        )
    return out


def design_labels(design_path: Path, plan_path: Path) -> list[str]:
    """The design's marker labels (as designed: the labels a mocap subject would carry).
    Loading the design and the plan also checks them as `calibrate` will."""
    from prs_mocap.rig.design import load_design

    return list(load_design(design_path, plan_path).markers.labels)


def trial_pool(trials: list[Path]) -> dict[str, Path]:
    """{file name: path} of the TRIALS arguments (folders give their *.c3d)."""
    pool: dict[str, Path] = {}
    for t in trials:
        files = sorted(t.glob("*.c3d")) if t.is_dir() else [t]
        for f in files:
            if f.name in pool and pool[f.name].resolve() != f.resolve():
                raise RunFileError(f"{f}: two trials named {f.name!r} ({pool[f.name]} and {f})")
            pool[f.name] = f
    return pool


def resolve_trials(
    captures: list[PlannedCapture], trials: list[Path], plan_path: Path
) -> tuple[dict[str, Path], list[Path]]:
    """({capture id: trial path}, trials given but in no plan entry).  Raises if a capture has no
    trial."""
    pool = trial_pool(trials)
    found, missing = {}, []
    for c in captures:
        name = Path(c.trial).name
        if name in pool:
            found[c.id] = pool[name]
        elif c.named and (plan_path.parent / c.trial).is_file():
            found[c.id] = plan_path.parent / c.trial
        elif not pool and not c.named and (plan_path.parent / c.trial).is_file():
            found[c.id] = plan_path.parent / c.trial
        else:
            missing.append(f"{c.id} -> {c.trial}")
    if missing:
        raise MissingFileError(
            f"{plan_path}: no trial file for {len(missing)} capture(s): {', '.join(missing)}"
            f" (give the files as TRIALS, or a 'trial' key per plan entry)"
        )
    used = {p.resolve() for p in found.values()}
    unused = [p for p in pool.values() if p.resolve() not in used]
    return found, unused


def match_labels(ct: C3DTrial, design: list[str]) -> tuple[list[int], list[str], list[int]]:
    """Map the file's labels to the design's: (indices kept, their design labels,
    unlabelled indices).

    The subject prefix (up to the last ':') is dropped; Vicon's unlabelled
    trajectories (``*<n>``) and empty labels are unlabelled.  Raises naming the
    file and every label that is not in the design.
    """
    known = set(design)
    keep, labs, unl, unknown = [], [], [], []
    for i, raw in enumerate(ct.raw_labels):
        lab = raw.rsplit(":", 1)[-1].strip()
        if not lab or lab.startswith("*"):
            unl.append(i)
        elif lab in known:
            keep.append(i)
            labs.append(lab)
        else:
            unknown.append(raw)
    if unknown:
        raise RunFileError(
            f"{ct.path}: {len(unknown)} label(s) not in the design: {', '.join(unknown)}"
            f" (design labels: {', '.join(sorted(design))})"
        )
    dup = sorted({lab for lab in labs if labs.count(lab) > 1})
    if dup:
        raise RunFileError(
            f"{ct.path}: label(s) {', '.join(dup)} appear more than once (after the subject prefix)"
        )
    return keep, labs, unl


def _sha256(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def capture_record(
    cid: str, ct: C3DTrial, design: list[str], cfg: TrialConfig
) -> tuple[dict, dict]:
    """(RUN/reconstruction/<cid>.json content, source entry) of one trial.  Errors name the file."""
    keep, labs, unl = match_labels(ct, design)
    X = ct.trial.X
    try:
        s = summarise(Trial(labs, X[:, keep], ct.trial.rate_hz), cfg)
    except ValueError as e:
        raise RunFileError(f"{ct.path}: {e}") from None
    u = (
        summarise(Trial([f"*{i}" for i in unl], X[:, unl], ct.trial.rate_hz), cfg).markers
        if unl
        else {}
    )
    warnings = [f"capture {cid!r}: marker {lab!r} dropped: {why}" for lab, why in s.dropped.items()]
    absent = sorted(set(design) - set(labs))
    std = np.array([m["scatter_mm"] for m in s.markers.values()]) if s.markers else np.zeros((0, 3))
    rec = {
        "capture": cid,
        "markers": s.markers,
        "unlabelled": list(u.values()),
        "frames": ct.trial.frames,
        "scatter_mm": {
            "std_mean_mm": std.mean(axis=0).tolist() if len(std) else None,
            "std_max_mm": std.max(axis=0).tolist() if len(std) else None,
        },
        "warnings": warnings,
        "source": {"kind": SOURCE, "trial": ct.path.name},
    }
    src = {
        "trial": str(ct.path),
        "sha256": _sha256(ct.path),
        "frames": ct.trial.frames,
        "rate_hz": ct.trial.rate_hz,
        "units": ct.units,
        "gaps": ct.gaps,
        "subjects": sorted({r.rsplit(":", 1)[0] for r in ct.raw_labels if ":" in r}),
        "markers": len(s.markers),
        "dropped": s.dropped,
        "not_in_trial": absent,
        "unlabelled": len(u),
    }
    return rec, src


def _check_out(out: Path, design_path: Path, plan_path: Path) -> None:
    """Refuse an output folder whose inputs or reconstructions are not this import's kind."""
    for src, name in ((design_path, "design.toml"), (plan_path, "plan.json")):
        dst = out / name
        if dst.exists() and dst.resolve() != src.resolve() and dst.read_bytes() != src.read_bytes():
            raise RunFileError(f"{dst}: already holds a different {name}; import into a new folder")
    rec = out / "reconstruction"
    if any(rec.glob("*.json")) and not (rec / "source.json").exists():
        raise RunFileError(
            f"{rec}: holds reconstructions that did not come from C3D trials; "
            f"import into a new folder"
        )


def import_c3d(
    design_path: Path,
    plan_path: Path,
    trials: list[Path],
    out: Path,
    cfg: TrialConfig | None = None,
    log=print,
) -> dict:
    """Import one C3D trial per capture of the plan into RUN=out; returns source.json's content."""
    cfg = cfg or TrialConfig()
    design_path, plan_path = Path(design_path), Path(plan_path)
    labels = design_labels(design_path, plan_path)
    captures = read_plan_captures(plan_path)
    found, unused = resolve_trials(captures, [Path(t) for t in trials], plan_path)
    _check_out(out, design_path, plan_path)
    # read and check everything first: nothing is written unless every trial is good
    recs, sources = {}, {}
    for c in captures:
        recs[c.id], sources[c.id] = capture_record(c.id, read_trial(found[c.id]), labels, cfg)
    # then write, each file atomically; the inputs first so RUN is analysable as soon as it is
    # complete
    write_bytes_atomic(out / "design.toml", design_path.read_bytes())
    write_bytes_atomic(out / "plan.json", plan_path.read_bytes())
    for cid, rec in recs.items():
        write_json(out / "reconstruction" / f"{cid}.json", rec)
    # the cameras are the mocap system's own calibration: estimated, as the image route's
    write_json(
        out / "reconstruction" / "cameras_used.json",
        {
            "cameras": "estimated",
            "source": SOURCE,
            "note": "the mocap system's own camera calibration",
        },
    )
    source = {
        "source": SOURCE,
        "world_frame": WORLD_FRAME,
        "config": asdict(cfg),
        "design": str(design_path),
        "plan": str(plan_path),
        "captures": sources,
        "unused_trials": [str(p) for p in unused],
    }
    write_json(out / "reconstruction" / "source.json", source)
    for cid, s in sources.items():
        extra = "".join(
            [
                f", dropped {', '.join(f'{k} ({v})' for k, v in s['dropped'].items())}"
                if s["dropped"]
                else "",
                f", not in the trial: {', '.join(s['not_in_trial'])}" if s["not_in_trial"] else "",
            ]
        )
        log(
            f"  {cid}: {Path(s['trial']).name}, {s['frames']} frames at {s['rate_hz']:g} Hz "
            f"({s['units']}), "
            f"{s['markers']} markers{extra}"
        )
    for p in unused:
        log(f"  warning: {p} is in no capture of the plan; ignored")
    return source


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "import-c3d",
        help="reconstructions of a plan's captures from C3D trials of a real mocap system",
    )
    p.add_argument(
        "design", type=Path, help="design.toml (the manipulator and marker layout as designed)"
    )
    p.add_argument(
        "plan",
        type=Path,
        help="plan.json (captures with commanded q; optional 'trial' file per entry)",
    )
    p.add_argument(
        "trials",
        type=Path,
        nargs="*",
        help="C3D trials (files or folders); default <capture id>.c3d",
    )
    p.add_argument("--out", type=Path, required=True, help="the run folder to write")
    d = TrialConfig()
    p.add_argument(
        "--common-ratio",
        type=float,
        default=d.common_ratio,
        help="error common to a trial's frames as a fraction of one frame's scatter "
        f"(variance ratio; default {d.common_ratio})",
    )
    p.add_argument(
        "--common-shape",
        choices=COMMON_SHAPES,
        default=d.common_shape,
        help="shape of that common error: 'trial' pools the scatter shapes of the trial's markers "
        "(the camera geometry they share), 'own' keeps each marker's own (default "
        f"{d.common_shape})",
    )
    p.add_argument(
        "--cov-floor-mm",
        type=float,
        default=d.cov_floor_mm,
        help="sigma (mm) added in quadrature to each marker's covariance of the mean "
        f"(default {d.cov_floor_mm})",
    )
    p.add_argument(
        "--min-frames",
        type=int,
        default=d.min_frames,
        help=f"fewest frames a trial, and a marker in it, needs (default {d.min_frames})",
    )
    p.add_argument(
        "--min-presence",
        type=float,
        default=d.min_presence,
        help=f"fewest fraction of a trial's frames a marker needs (default {d.min_presence})",
    )

    def _run(a: argparse.Namespace) -> int:
        cfg = TrialConfig(
            cov_floor_mm=a.cov_floor_mm,
            common_ratio=a.common_ratio,
            common_shape=a.common_shape,
            min_frames=a.min_frames,
            min_presence=a.min_presence,
        )
        src = import_c3d(a.design, a.plan, a.trials, a.out, cfg)
        print(
            f"imported {len(src['captures'])} captures into {a.out / 'reconstruction'} "
            f"(world frame: {WORLD_FRAME}); next: prs-mocap calibrate {a.out}"
        )
        return 0

    p.set_defaults(func=_run)
