"""Round trip through C3D: a rendered run's captures exported as per-trial C3D,
imported into a new folder that holds only design.toml and plan.json, and
calibrated there; the ML parameters against the original run's.

A C3D trial carries no per-view information, so the imported covariances come
from the frame scatter (S / n, plus the error common to the frames: ``--common-ratio``
times the marker's scale in the ``--common-shape``, pooled over the trial's
markers by default, plus ``--cov-floor-mm``) instead of the image route's
per-view propagation: the means are the same numbers (to C3D's float32),
the weights are not.  Target: every ML parameter within a quarter of its standard
error of the original's.  Prints, per parameter, |diff| / SE (the original run's SE)
and the ratio of the two runs' SEs, then the maximum; exit status 1 above the target.

    .venv/bin/python benchmarks/bench_c3d_round_trip.py RUN --out NEW
        [--common-shape trial|own] [--cov-floor-mm S] [--common-ratio R] [--wishart K]

``--wishart K``: the floor that a marker's own frame scatter meets as its weight
(``--common-shape own``).  K times, the image route's own means are re-weighted
with the sample covariance of ``frames`` Gaussian draws from the image route's
own covariance of each marker (what a scatter over that many frames would give
if it were exactly right in expectation), calibrated, and compared in the same
way.  The default trial-pooled shape is not bound by it: its shape is the mean
of a trial's ~24 markers' scatters.

RUN must have been made by `prs-mocap run` (results/trials/*.c3d, or
reconstruction/frames/*.npz to export them from, and results/parameters_ml.json).
NEW is emptied first.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np

from prs_mocap.calibration.ml import flatten_params, key_names
from prs_mocap.common.io import read_json, write_json
from prs_mocap.formats.c3d_import import import_c3d
from prs_mocap.formats.exports import export_trials
from prs_mocap.reconstruction.trials import COMMON_SHAPES, TrialConfig
from prs_mocap.reports.evaluation import normalised_errors
from prs_mocap.stages.calibrate import calibrate_run


def markers_se(params: dict) -> dict:
    """The ML standard errors from the markers alone: "standard_errors_markers" when the fit
    also carries the cameras' own uncertainty (calibration/camera_term.py), which a C3D route
    cannot know and both routes share, else "standard_errors".  The target figure divides
    by the ORIGINAL run's markers-only SE (like with like); the honest-SE figure is printed
    too."""
    return params.get("standard_errors_markers") or params["standard_errors"]


def compare(orig: dict, new: dict) -> list[tuple[str, float, float, float]]:
    """[(key, diff, markers-only SE of the original, SE new / SE original)] over the
    parameters with SE > 0."""
    names = key_names()
    d = flatten_params(new) - flatten_params(orig)
    se0 = flatten_params(markers_se(orig))
    se1 = flatten_params(markers_se(new))
    return [
        (n, float(d[k]), float(se0[k]), float(se1[k] / se0[k]))
        for k, n in enumerate(names)
        if se0[k] > 0
    ]


def wishart_floor(
    run: Path, new: Path, k: int, frames: int, seed: int = 0
) -> list[tuple[float, float]]:
    """[(max, RMS) of |diff|/SE over the first-order parameters] of k re-weightings (see
    the module's docstring)."""
    rng = np.random.default_rng(seed)
    orig = read_json(run / "results" / "parameters_ml.json")
    out = []
    for j in range(k):
        w = new.with_name(f"{new.name}-wishart{j}")
        if w.exists():
            shutil.rmtree(w)
        (w / "reconstruction").mkdir(parents=True)
        for f in ("design.toml", "plan.json", "reconstruction/cameras_used.json"):
            shutil.copy(new / f, w / f)
        for cid in [c["id"] for c in read_json(run / "plan.json")["captures"]]:
            rec = json.loads((run / "reconstruction" / f"{cid}.json").read_text())
            for m in rec["markers"].values():
                Z = rng.normal(size=(frames, 3)) @ np.linalg.cholesky(np.asarray(m["cov"])).T
                m["cov"] = np.cov(Z.T).tolist()
            write_json(w / "reconstruction" / f"{cid}.json", rec)
        calibrate_run(w, "ml")
        e = normalised_errors(
            {
                **read_json(w / "results" / "parameters_ml.json"),
                "standard_errors": markers_se(orig),
            },
            orig,
        )
        out.append((e["max_abs"], e["rms"]))
        shutil.rmtree(w)
    return out


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--cov-floor-mm", type=float, default=TrialConfig().cov_floor_mm)
    ap.add_argument("--common-ratio", type=float, default=TrialConfig().common_ratio)
    ap.add_argument("--common-shape", choices=COMMON_SHAPES, default=TrialConfig().common_shape)
    ap.add_argument(
        "--wishart",
        type=int,
        default=0,
        help="re-weightings of the image route's means (see above)",
    )
    ap.add_argument(
        "--wishart-frames", type=int, help="frames of those scatters (default: the trials')"
    )
    return ap.parse_args(argv)


def round_trip(run: Path, new: Path, cfg: TrialConfig) -> list[str]:
    """Export RUN's trials (when missing), import them into an emptied NEW that holds only
    RUN's design and plan, and calibrate there (ML).  Returns the capture ids."""
    plan = read_json(run / "plan.json", "plan")
    ids = [c["id"] for c in plan["captures"]]
    trials = run / "results" / "trials"
    if not all((trials / f"{i}.c3d").exists() for i in ids):
        export_trials(run, ids)
    if new.exists():
        shutil.rmtree(new)
    new.mkdir(parents=True)
    # the new folder starts with only what a user has: the design and the plan
    shutil.copy(run / "design.toml", new / "design.toml")
    shutil.copy(run / "plan.json", new / "plan.json")
    import_c3d(new / "design.toml", new / "plan.json", [trials], new, cfg, log=lambda *_: None)
    calibrate_run(new, "ml")
    return ids


def print_parameters(rows, a, n_captures: int) -> float:
    """The per-parameter table and its maximum |diff|/SE (returned)."""
    print(
        f"ML parameters, C3D round trip ({n_captures} captures, common ratio {a.common_ratio}, "
        f"common shape {a.common_shape}, "
        f"cov floor {a.cov_floor_mm} mm) vs the image route:"
    )
    print(f"{'parameter':<12}{'diff':>12}{'SE':>12}{'|diff|/SE':>11}{'SE_c3d/SE':>11}")
    for n, dv, se, ratio in rows:
        print(f"{n:<12}{dv:12.2e}{se:12.2e}{abs(dv) / se:11.3f}{ratio:11.2f}")
    z = np.array([abs(dv) / se for _, dv, se, _ in rows])
    worst = rows[int(np.argmax(z))][0]
    print(
        f"max |diff|/SE = {z.max():.3f} ({worst}), RMS {np.sqrt(np.mean(z**2)):.3f}, "
        f"over {len(z)} parameters; target < 0.25"
    )
    return float(z.max())


def print_first_order(run: Path, orig: dict, back: dict) -> None:
    """The same over the first-order parameters of `evaluate`'s normalised errors (the
    Table-1 set), and each route against the truth when RUN has it."""
    ne = normalised_errors(back, orig)
    ne_se = normalised_errors({**back, "standard_errors": markers_se(orig)}, orig)
    print(
        f"first-order parameters ({ne_se['n']}): max |diff|/SE {ne_se['max_abs']:.3f} "
        f"({ne_se['worst']}), RMS {ne_se['rms']:.3f}  [with the C3D route's own SEs: max "
        f"{ne['max_abs']:.3f}]"
    )
    if orig.get("standard_errors_markers"):
        hon = normalised_errors({**back, "standard_errors": orig["standard_errors"]}, orig)
        print(
            f"  over the image route's SEs with the cameras' uncertainty: max {hon['max_abs']:.3f} "
            f"({hon['worst']}), RMS {hon['rms']:.3f}"
        )
    truth = run / "truth" / "parameters.json"
    if truth.exists():  # evaluation only: how far each route is from the truth
        t = read_json(truth)
        for name, p in (("image route", orig), ("C3D route", back)):
            e = normalised_errors(p, t)
            print(
                f"{name}: (estimate - truth)/SE over {e['n']} first-order parameters: RMS "
                f"{e['rms']:.2f}, max {e['max_abs']:.2f} ({e['worst']})"
            )


def print_wishart(run: Path, new: Path, k: int, frames: int | None) -> None:
    if not frames:  # the trials' median frame count
        sources = read_json(new / "reconstruction" / "source.json")["captures"].values()
        frames = int(np.median([s["frames"] for s in sources]))
    for j, (mx, rms) in enumerate(wishart_floor(run, new, k, frames)):
        print(
            f"image route's means, weights from {frames}-frame scatters of its own covariances "
            f"#{j}: first-order max |diff|/SE {mx:.3f}, RMS {rms:.3f}"
        )


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    run, new = a.run, a.out
    cfg = TrialConfig(
        cov_floor_mm=a.cov_floor_mm, common_ratio=a.common_ratio, common_shape=a.common_shape
    )
    ids = round_trip(run, new, cfg)
    orig, back = (
        read_json(run / "results" / "parameters_ml.json"),
        read_json(new / "results" / "parameters_ml.json"),
    )
    z_max = print_parameters(compare(orig, back), a, len(ids))
    print_first_order(run, orig, back)
    if a.wishart:
        print_wishart(run, new, a.wishart, a.wishart_frames)
    return 0 if z_max < 0.25 else 1


if __name__ == "__main__":
    sys.exit(main())
