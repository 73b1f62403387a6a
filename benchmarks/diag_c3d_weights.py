"""Which weights a C3D round trip needs: the imported means re-weighted by other
covariance models, calibrated (ML), and compared with the image route.

A diagnostic beside benchmarks/bench_c3d_round_trip.py (run that first: it makes
NEW, the imported folder).  Every variant keeps NEW's means (the C3D trials'
frames) and replaces each marker's covariance of the mean; the figure is issue
18's, max |diff| / SE over the first-order parameters, SE the ORIGINAL (image
route) run's.  Some variants read what a C3D does not have (marked "oracle":
the image route's own covariances, n_views and rms_px): they say what the
weights are missing, not what an importer can do.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/diag_c3d_weights.py RUN NEW [--bootstrap K]

``--bootstrap K``: the spread of the figure over the scatter's own noise.  K
times, every trial's frames are resampled with replacement (the means kept:
only the weights are redrawn), and the "own" and "trial" weights are
calibrated again.

Variants (S the marker's frame scatter, n its frames, c the common ratio 0.05,
P a unit-determinant shape, s = tr(P^-1 S) / 3 the marker's scale in it):

- own:            S (1/n + c)                     (import-c3d --common-shape own)
- trial:          S / n + c s P_trial             (the default: P pooled over the trial's markers)
- shrink L:       s' ((1-L) shape(S) + L P_trial) (1/n + c), both parts shrunk
- body / views:   P pooled per body, or per (trial, n_views) (n_views: oracle, as a
                  camera-contribution mask would give)
- birge:          trial, times max(1, chi2/dof) of the image route's mean, from its
                  rms_px and n_views and a 0.0081 px sigma of a mean centroid (oracle:
                  the best a per-frame residual in the C3D could stand for)
- image shape / image scale: oracle, one of the two from the image covariance
- image cov:      oracle, the image route's covariances on the C3D means (the means' share)
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from prs_mocap.common.io import read_json, write_json  # noqa: E402
from prs_mocap.reports.evaluation import normalised_errors  # noqa: E402
from prs_mocap.stages.calibrate import calibrate_run  # noqa: E402
from prs_mocap.reconstruction.trials import pooled_shape, unit_shape  # noqa: E402
from prs_mocap.formats.c3d_trials import read_trial  # noqa: E402

C = 0.05
SIG_MEAN_PX = 0.0081  # sqrt(0.035^2 / 120 + 0.0075^2): a mean centroid's sigma on the default scene


def _scale(P: np.ndarray, S: np.ndarray) -> float:
    return float(np.trace(np.linalg.solve(P, S)) / 3)


def calibrate_with(run: Path, new: Path, covs: dict) -> dict:
    """NEW's means with ``covs`` {capture: {label: 3x3}}, calibrated; normalised errors
    against the original run's ML with the original's SEs."""
    w = new.with_name(new.name + "-diag")
    if w.exists():
        shutil.rmtree(w)
    shutil.copytree(new, w)
    for cid, d in covs.items():
        p = w / "reconstruction" / f"{cid}.json"
        rec = json.loads(p.read_text())
        for lab, m in rec["markers"].items():
            m["cov"] = np.asarray(d[lab]).tolist()
        write_json(p, rec)
    with contextlib.redirect_stdout(io.StringIO()):
        calibrate_run(w, "ml")
    orig = read_json(run / "results" / "parameters_ml.json")
    back = read_json(w / "results" / "parameters_ml.json")
    shutil.rmtree(w)
    # the markers-only SEs when the fit also carries the cameras' (bench_c3d_round_trip.markers_se)
    se = orig.get("standard_errors_markers") or orig["standard_errors"]
    return normalised_errors({**back, "standard_errors": se}, orig)


def scatters(frames: dict) -> tuple[dict, dict]:
    """{capture: {label: (F, 3) mm, NaN gaps}} -> (sample covariances, frame counts) of the frames seen."""
    S, n = {}, {}
    for i, d in frames.items():
        S[i], n[i] = {}, {}
        for lab, X in d.items():
            X = X[np.isfinite(X).all(axis=1)]
            S[i][lab], n[i][lab] = np.cov(X.T), len(X)
    return S, n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("new", type=Path, help="the folder bench_c3d_round_trip.py imported into")
    ap.add_argument(
        "--bootstrap", type=int, default=0, help="frame resamplings of the own and trial weights"
    )
    a = ap.parse_args()
    run, new = a.run, a.new
    ids = [c["id"] for c in read_json(run / "plan.json")["captures"]]
    img = {i: read_json(run / "reconstruction" / f"{i}.json")["markers"] for i in ids}
    labs = {i: sorted(read_json(new / "reconstruction" / f"{i}.json")["markers"]) for i in ids}
    frames = {}
    for i in ids:
        t = read_trial(run / "results" / "trials" / f"{i}.c3d").trial
        names = [x.split(":")[-1] for x in t.labels]
        frames[i] = {lab: t.X[:, names.index(lab)] for lab in labs[i]}
    S, n = scatters(frames)

    def model(common, shrink=None, factor=lambda i, lab: 1.0, S=S):
        covs = {}
        for i in ids:
            covs[i] = {}
            for lab in labs[i]:
                s, m = S[i][lab], n[i][lab]
                P = common(i, lab)
                if shrink is None:
                    cov = s / m + C * _scale(P, s) * P
                else:
                    Q = unit_shape((1 - shrink) * unit_shape(s)[0] + shrink * P)[0]
                    cov = _scale(Q, s) * Q * (1 / m + C)
                covs[i][lab] = cov * factor(i, lab)
        return covs

    trial_P = {i: pooled_shape(np.array([S[i][k] for k in labs[i]])) for i in ids}
    if a.bootstrap:
        rng = np.random.default_rng(0)
        print(
            f"bootstrap of the frames (means kept), {a.bootstrap} resamplings: max |diff|/SE (RMS)"
        )
        for k in range(a.bootstrap):
            Sb, _ = scatters(
                {
                    i: {lab: X[rng.integers(0, len(X), len(X))] for lab, X in d.items()}
                    for i, d in frames.items()
                }
            )
            Pb = {i: pooled_shape(np.array([Sb[i][lab] for lab in labs[i]])) for i in ids}
            eo = calibrate_with(run, new, model(lambda i, lab: unit_shape(Sb[i][lab])[0], S=Sb))
            et = calibrate_with(run, new, model(lambda i, lab: Pb[i], S=Sb))
            print(
                f"  #{k}: own {eo['max_abs']:.3f} ({eo['rms']:.3f})   trial {et['max_abs']:.3f} ({et['rms']:.3f})"
            )
        return 0

    def pooled_by(key):
        cache = {}

        def P(i, lab):
            g = (i, key(i, lab))
            if g not in cache:
                cache[g] = pooled_shape(np.array([S[i][k] for k in labs[i] if key(i, k) == g[1]]))
            return cache[g]

        return P

    def birge(i, lab):
        m = img[i][lab]
        v = m["n_views"]
        return max(1.0, v * m["rms_px"] ** 2 / SIG_MEAN_PX**2 / max(2 * v - 3, 1))

    def image_scale(i, lab):  # the marker's own scatter shape at the image covariance's scale
        return np.cbrt(
            np.linalg.det(img[i][lab]["cov"]) / np.linalg.det(S[i][lab] * (1 / n[i][lab] + C))
        )

    own = lambda i, lab: unit_shape(S[i][lab])[0]  # noqa: E731
    variants = [
        ("own", model(own)),
        ("trial", model(lambda i, lab: trial_P[i])),
        ("shrink 0.5", model(lambda i, lab: trial_P[i], shrink=0.5)),
        ("shrink 0.75", model(lambda i, lab: trial_P[i], shrink=0.75)),
        ("body", model(pooled_by(lambda i, lab: lab.rsplit(".", 1)[0]))),
        ("views (oracle)", model(pooled_by(lambda i, lab: img[i][lab]["n_views"]))),
        ("birge (oracle)", model(lambda i, lab: trial_P[i], factor=birge)),
        ("own, birge (oracle)", model(own, factor=birge)),
        (
            "image shape (oracle)",
            {
                i: {
                    lab: np.asarray(img[i][lab]["cov"])
                    * np.cbrt(
                        np.linalg.det(S[i][lab] * (1 / n[i][lab] + C))
                        / np.linalg.det(img[i][lab]["cov"])
                    )
                    for lab in labs[i]
                }
                for i in ids
            },
        ),
        ("image scale (oracle)", model(own, factor=image_scale)),
        ("image cov (oracle)", {i: {lab: img[i][lab]["cov"] for lab in labs[i]} for i in ids}),
    ]
    print(
        f"C3D means of {new}, re-weighted; ML against {run}'s, SE the original's (first-order parameters)"
    )
    print(f"{'weights':<24}{'max |diff|/SE':>14}{'worst':>12}{'RMS':>8}")
    for name, covs in variants:
        e = calibrate_with(run, new, covs)
        print(f"{name:<24}{e['max_abs']:14.3f}{e['worst']:>12}{e['rms']:8.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
