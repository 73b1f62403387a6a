"""Monte Carlo benchmark of the calibration on the as-built manipulator.

N runs (default 200) of Gaussian marker noise (sigma per coordinate, default
0.1 mm, covariances sigma^2 I given to the ML fit) on the Phase I + II
captures of scenes/as_built.toml.  Per parameter (the design's keys + q_offset):

- ML: bias, RMS error, mean predicted standard error, the Cramer-Rao bound
  (sqrt diag of G (J^T Sigma^-1 J)^-1 G^T at the truth), RMS/SE and RMS/CRB
  (target within 1.2x);
- the paper's method: bias without noise, RMS error with noise, RMS/CRB.

Runs are independent and spread over processes (--jobs, default 2); each ML
fit starts from its own geometric estimates.

    .venv/bin/python benchmarks/bench_calibration.py [--runs N] [--sigma MM] [--jobs J]
        [--scene S] [--seed N] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from multiprocessing import Pool
from pathlib import Path

# one BLAS thread per process (the runs are spread over processes), before numpy loads
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from prs_mocap.calibration.api import gauge_q_offset  # noqa: E402
from prs_mocap.calibration.ml import (  # noqa: E402
    calibrate_ml,
    cramer_rao,
    flatten_params,
    key_names,
)
from prs_mocap.calibration.paper import calibrate_paper  # noqa: E402
from prs_mocap.calibration.plan_checks import check_plan  # noqa: E402
from prs_mocap.calibration.simulate import exact_marker_array, simulate_observations  # noqa: E402
from prs_mocap.rig.as_built import as_built_geometry  # noqa: E402
from prs_mocap.rig.geometry import design_geometry  # noqa: E402
from prs_mocap.rig.markers import marker_set  # noqa: E402
from prs_mocap.rig.scene import load_scene  # noqa: E402
from prs_mocap.rig.schedules import manipulator_captures  # noqa: E402
from prs_mocap.rig.truth import truth_parameters  # noqa: E402

_STATE: dict = {}


def _init(scene_path: str, sigma: float) -> None:
    scene = load_scene(scene_path)
    design = design_geometry(scene)
    geom = as_built_geometry(scene)
    caps = [c for c in manipulator_captures(scene, design) if c.kind != "validation"]
    _STATE.update(
        scene=scene,
        design=design,
        geom=geom,
        caps=caps,
        sigma=sigma,
        exact=exact_marker_array(scene, geom, caps),
    )


def _run(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    s = _STATE
    obs = simulate_observations(
        s["scene"], s["geom"], s["caps"], sigma=s["sigma"], rng=seed, exact=s["exact"]
    )
    t0 = time.perf_counter()
    res = calibrate_ml(obs, s["caps"], s["design"])
    dt = time.perf_counter() - t0
    paper = calibrate_paper(obs, s["caps"])
    paper["q_offset"] = [np.nan] * 3
    return (
        flatten_params(res.params.to_dict()),
        flatten_params(res.params.standard_errors),
        flatten_params(paper),
        dt,
    )


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--sigma", type=float, default=0.1, help="marker noise per coordinate, mm")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--scene", default="scenes/as_built.toml")
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--json", help="write the tables as JSON here")
    return ap.parse_args(argv)


def references(sigma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(true parameters in the fit's gauge, Cramer-Rao bounds, the paper's method's error
    without noise) of the loaded scene (_STATE)."""
    s = _STATE
    truth = truth_parameters(s["geom"])
    design_origin = [l.rail_origin.tolist() for l in s["design"].legs]
    t = flatten_params(truth)
    t[-3:] = gauge_q_offset(truth, design_origin)
    plan = check_plan(
        s["caps"], simulate_observations(s["scene"], s["geom"], s["caps"], exact=s["exact"])
    )
    ms = marker_set(s["scene"], s["geom"])
    crb = cramer_rao(s["design"], s["geom"], dict(zip(ms.labels, ms.local)), plan, sigma)
    # paper's method without noise: its bias on the as-built geometry
    exact_obs = simulate_observations(s["scene"], s["geom"], s["caps"], exact=s["exact"])
    paper0 = calibrate_paper(exact_obs, s["caps"])
    paper0["q_offset"] = [np.nan] * 3
    return t, crb, flatten_params(paper0) - t


def monte_carlo(a) -> tuple[list, float]:
    """The runs' (ML estimate, ML SE, paper estimate, fit seconds), and the wall seconds."""
    t0 = time.time()
    seeds = list(range(a.seed, a.seed + a.runs))
    if a.jobs > 1:
        with Pool(a.jobs, initializer=_init, initargs=(a.scene, a.sigma)) as pool:
            out = pool.map(_run, seeds, chunksize=max(1, a.runs // (4 * a.jobs)))
    else:
        out = [_run(k) for k in seeds]
    return out, time.time() - t0


def table(out, t, crb, paper_bias0) -> list[dict]:
    """Prints the per-parameter table; returns its rows."""
    est = np.array([o[0] for o in out])
    se = np.array([o[1] for o in out])
    pap = np.array([o[2] for o in out])
    err = est - t
    bias, rms = err.mean(axis=0), np.sqrt((err**2).mean(axis=0))
    mse = np.sqrt((se**2).mean(axis=0))
    perr = pap - t
    prms = np.sqrt((perr**2).mean(axis=0))
    pmed = np.median(np.abs(perr), axis=0)  # the paper's errors have heavy tails
    hdr = (
        f"{'parameter':14s} {'truth':>12s} | {'ML bias':>10s} {'ML RMS':>10s} {'mean SE':>10s} "
        f"{'CRB':>10s} {'RMS/SE':>7s} {'RMS/CRB':>7s} | {'paper bias0':>11s} {'paper RMS':>10s} "
        f"{'RMS/CRB':>8s}"
    )
    print(hdr)
    print("-" * len(hdr))
    rows = []
    for k, nm in enumerate(key_names()):
        unit = nm.startswith(("s_p", "s_r"))
        # |component| ~ 1: 2nd order
        first_order = crb[k] > 1e-9 and not (unit and abs(t[k]) > 0.999)
        r_se = rms[k] / mse[k] if mse[k] > 1e-12 else np.nan
        r_crb = rms[k] / crb[k] if crb[k] > 1e-12 else np.nan
        p_crb = prms[k] / crb[k] if crb[k] > 1e-12 else np.nan
        flag = "" if first_order else "  (2nd order / exact)"
        print(
            f"{nm:14s} {t[k]:12.5f} | {bias[k]:10.2e} {rms[k]:10.2e} {mse[k]:10.2e} "
            f"{crb[k]:10.2e} {r_se:7.3f} {r_crb:7.3f} | {paper_bias0[k]:11.2e} {prms[k]:10.2e} "
            f"{p_crb:8.2f} {pmed[k]:10.2e}{flag}"
        )
        rows.append(
            dict(
                parameter=nm,
                truth=t[k],
                ml_bias=bias[k],
                ml_rms=rms[k],
                ml_mean_se=mse[k],
                crb=crb[k],
                ml_rms_over_se=r_se,
                ml_rms_over_crb=r_crb,
                paper_bias_noise_free=paper_bias0[k],
                paper_rms=prms[k],
                paper_rms_over_crb=p_crb,
                paper_median_abs=pmed[k],
                first_order=bool(first_order),
            )
        )
    return rows


def summary(rows: list[dict], paper_bias0: np.ndarray, runs: int) -> None:
    """The ratios over the first-order parameters."""
    ok = [r for r in rows if r["first_order"]]
    rs = np.array([r["ml_rms_over_se"] for r in ok])
    rc = np.array([r["ml_rms_over_crb"] for r in ok])
    # a finite Monte Carlo RMS has relative standard error ~ 1/sqrt(2N)
    print(
        f"\nML RMS/SE : median {np.median(rs):.3f}, range [{rs.min():.3f}, {rs.max():.3f}], "
        f"{np.mean((rs > 1 / 1.2) & (rs < 1.2)) * 100:.0f}% within 1.2x"
    )
    print(
        f"ML RMS/CRB: median {np.median(rc):.3f}, range [{rc.min():.3f}, {rc.max():.3f}], "
        f"{np.mean((rc > 1 / 1.2) & (rc < 1.2)) * 100:.0f}% within 1.2x "
        f"(MC sampling spread of an RMS ~ +-{100 / np.sqrt(2 * runs):.0f}%)"
    )
    p = np.array([r["paper_rms_over_crb"] for r in ok])
    print(
        f"paper RMS/CRB: median {np.nanmedian(p):.2f}, max {np.nanmax(p):.2f}; "
        f"paper noise-free bias: max |S| {np.abs(paper_bias0[27:36]).max():.3f} mm, "
        f"max |l| {np.abs(paper_bias0[36:39]).max():.3f} mm, r_p {paper_bias0[39]:.4f} mm"
    )


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    _init(a.scene, a.sigma)
    t, crb, paper_bias0 = references(a.sigma)
    out, wall = monte_carlo(a)
    fit_s = np.array([o[3] for o in out])
    print(
        f"Monte Carlo: {a.runs} runs, sigma {a.sigma} mm, scene {a.scene}; {wall:.1f} s wall "
        f"({a.jobs} jobs), ML fit {fit_s.mean():.2f} s mean"
    )
    print(
        "units: mm for points/lengths/q_offset, deg for alpha/beta, unitless for unit-vector "
        "components"
    )
    rows = table(out, t, crb, paper_bias0)
    summary(rows, paper_bias0, a.runs)
    if a.json:
        Path(a.json).write_text(
            json.dumps({"runs": a.runs, "sigma_mm": a.sigma, "rows": rows}, indent=1, default=float)
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
