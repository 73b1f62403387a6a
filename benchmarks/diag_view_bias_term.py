"""Diagnostic (evaluation side: reads RUN/truth): would a centroid bias common to the
captures make the ML's standard errors honest on a large plan?

The ML covariance treats the captures as independent, so a marker image's bias that
repeats from capture to capture (the render's centroid floor, ~0.005 px, does not fall
with more samples; a real lab's marker shape and gluing do the same) averages away in
the SEs but not in the errors. This adds, on top of the cameras' term, a bias of
``--bias-px`` per (label, camera), shared by every capture, carried into the parameters
with the same first-order sensitivities as calibration/camera_term.py:
dX / du_i = H^-1 A_i^T / sigma_i^2 for view i of a marker. It fits the ML on a copy of
RUN's inputs (no renders) in OUT, evaluates it, and prints the normalised errors with
and without the term.

    PYTHONPATH=. .venv/bin/python benchmarks/diag_view_bias_term.py RUN OUT [--bias-px 0.005]

Session 9: 0.005 px took the planned as_built run from normalised RMS 1.72 to 1.01
(max 4.00 -> 2.12), and the default scene's paper plan from 0.74 to 0.68.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np

import prs_mocap.calibration.ml as ml
from prs_mocap.calibration.camera_term import _jacobians, camera_parameter_covariance
from prs_mocap.reports.evaluation import evaluate_all
from prs_mocap.stages.calibrate import calibrate_run


def bias_sensitivities(term, obs, captures, labels, mask) -> np.ndarray:
    """(C, M, 3, 2 L K) dX / d(bias of view (label, camera)) of the ML problem's markers."""
    cams = {c.name: c for c in term.cameras}
    names = list(term.covariance.names)
    K, L = len(names), len(labels)
    S = np.zeros(mask.shape + (3, 2 * L * K))
    for k, c in enumerate(captures):
        rec = (obs.views or {}).get(c, {})
        for n, lab in enumerate(labels):
            if not mask[k, n]:
                continue
            vn, sig = rec[lab]
            X = np.asarray(obs.markers[c][lab], float)[None]
            A = [_jacobians(cams[v], X)[0][0] for v in vn]
            w = [1.0 / s**2 for s in sig]
            Hi = np.linalg.inv(sum(wi * Ai.T @ Ai for Ai, wi in zip(A, w)))
            for v, Ai, wi in zip(vn, A, w):
                q = 2 * (n * K + names.index(v))
                S[k, n, :, q : q + 2] = Hi @ Ai.T * wi
    return S


def fit_with_bias(run: Path, bias_px: float) -> None:
    """calibrate_run(run, "ml") with the view-bias term added to the cameras' term."""
    seen = {}
    orig_sa, orig_cpc = ml.sensitivity_array, ml.camera_parameter_covariance

    def sa(term, obs, captures, labels, mask):
        seen.update(term=term, obs=obs, captures=captures, labels=labels, mask=mask)
        return orig_sa(term, obs, captures, labels, mask)

    def cpc(J, W, mask, S, cov_cam):
        out = orig_cpc(J, W, mask, S, cov_cam)
        Sb = bias_sensitivities(seen["term"], seen["obs"], seen["captures"], seen["labels"], mask)
        return out + camera_parameter_covariance(J, W, mask, Sb, bias_px**2 * np.eye(Sb.shape[-1]))

    ml.sensitivity_array, ml.camera_parameter_covariance = sa, cpc
    try:
        calibrate_run(run, "ml")
    finally:
        ml.sensitivity_array, ml.camera_parameter_covariance = orig_sa, orig_cpc


def _normalised(run: Path) -> dict:
    ev = json.loads((run / "results" / "evaluation.json").read_text())
    return ev["calibration"]["ml"]["normalised_error"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--bias-px", type=float, default=0.005)
    a = ap.parse_args(argv)
    if a.out.exists():
        sys.exit(f"{a.out}: exists; give a new folder")
    a.out.mkdir(parents=True)
    for name in ("cameras", "jobs", "truth", "reconstruction"):
        shutil.copytree(a.run / name, a.out / name)
    for name in ("design.toml", "plan.json", "scene.toml"):
        shutil.copy(a.run / name, a.out / name)
    os.symlink((a.run / "renders").resolve(), a.out / "renders")
    fit_with_bias(a.out, a.bias_px)
    evaluate_all(a.out)
    before, after = _normalised(a.run), _normalised(a.out)
    for what, ne in (("as run", before), (f"with a {a.bias_px:g} px view bias", after)):
        print(
            f"{what:<28} normalised RMS {ne['rms']:.3f}, max {ne['max_abs']:.2f} ({ne['worst']}), n {ne['n']}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
