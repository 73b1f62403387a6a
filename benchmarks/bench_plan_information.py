"""What a capture plan can tell: Cramer-Rao bounds of the ML calibration against targets.

For the scene's plan and variants (more Phase I / Phase II captures, a fourth
marker per leg), prints the CRB (sqrt diag of the inverse Fisher information at
the truth, isotropic marker noise sigma mm per coordinate) of the parameters
with accuracy targets (TARGETS), summed over components the way the errors are
reported: |A_i| (mm), l_i (mm), the angle of s_p,i and s_r,i (deg; the root sum
of squares of the unit-vector components' bounds). An unbiased estimator's RMS
error cannot be below these (benchmarks/bench_calibration.py shows the ML fit
reaching them: RMS/CRB ~1).

    .venv/bin/python benchmarks/bench_plan_information.py [--scene S] [--sigma MM ...]

The default sigmas are the marker errors per coordinate measured through the
rendered default scene: 0.0133 mm / sqrt(3) RMS 3D with the truth cameras
(0.0077 per coordinate) and 0.0169 / sqrt(3) (0.0098) with the estimated ones
(benchmarks/bench_camera_calibration.py prints both 3D errors of a run).
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import time

import numpy as np

from prs_mocap.calibration.ml import cramer_rao, key_names
from prs_mocap.calibration.plan_checks import check_plan
from prs_mocap.calibration.simulate import exact_marker_array, simulate_observations
from prs_mocap.rig.as_built import as_built_geometry
from prs_mocap.rig.geometry import design_geometry
from prs_mocap.rig.markers import marker_set
from prs_mocap.rig.scene import Scene, load_scene
from prs_mocap.rig.schedules import manipulator_captures

# accuracy targets (mm for A, S, l; deg for the s_p, s_r directions)
TARGETS = {"A2,A3": 0.2, "l": 0.03, "s_p": 0.005, "s_r": 0.005, "S": 0.05, "A1": 0.05}


def bounds(scene: Scene, sigma: float) -> dict[str, float]:
    """Worst leg's CRB per target group (mm or deg)."""
    design = design_geometry(scene)
    geom = as_built_geometry(scene)
    caps = [c for c in manipulator_captures(scene, design) if c.kind != "validation"]
    plan = check_plan(
        caps, simulate_observations(scene, geom, caps, exact=exact_marker_array(scene, geom, caps))
    )
    ms = marker_set(scene, geom)
    c = dict(
        zip(key_names(), cramer_rao(design, geom, dict(zip(ms.labels, ms.local)), plan, sigma))
    )

    def rss(key):
        return float(np.sqrt(sum(c[f"{key}.{a}"] ** 2 for a in "xyz")))

    return {
        "A1": rss("A[0]"),
        "A2,A3": max(rss("A[1]"), rss("A[2]")),
        "S": max(rss(f"S[{i}]") for i in range(3)),
        "l": max(c[f"l[{i}]"] for i in range(3)),
        "s_p": float(np.degrees(max(rss(f"s_p[{i}]") for i in range(3)))),
        "s_r": float(np.degrees(max(rss(f"s_r[{i}]") for i in range(3)))),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="scenes/vandriel2009.toml")
    ap.add_argument(
        "--sigma",
        type=float,
        nargs="+",
        default=[0.0077, 0.0098],
        help="marker noise per coordinate, mm",
    )
    a = ap.parse_args(argv)
    base = load_scene(a.scene)
    sch, mk = base.schedule, base.markers
    variants = [
        (
            f"scene plan ({sch.phase1_captures} + 3 x {sch.phase2_captures}), {mk.leg} leg markers",
            base,
        ),
        (
            "10 + 3 x 10 captures",
            dc.replace(base, schedule=dc.replace(sch, phase1_captures=10, phase2_captures=10)),
        ),
        (
            "20 + 3 x 20 captures",
            dc.replace(base, schedule=dc.replace(sch, phase1_captures=20, phase2_captures=20)),
        ),
        ("scene plan, 4 leg markers", dc.replace(base, markers=dc.replace(mk, leg=4))),
        (
            "20 + 3 x 20 captures, 4 leg markers",
            dc.replace(
                base,
                schedule=dc.replace(sch, phase1_captures=20, phase2_captures=20),
                markers=dc.replace(mk, leg=4),
            ),
        ),
    ]
    keys = list(TARGETS)
    print(f"Cramer-Rao bounds, scene {a.scene}; worst leg; mm for A, S, l; deg for s_p, s_r")
    hdr = f"{'plan':44s} {'sigma':>7s} " + " ".join(f"{k:>8s}" for k in keys)
    print(hdr)
    print("-" * len(hdr))
    print(f"{'target':44s} {'':>7s} " + " ".join(f"{TARGETS[k]:8.3f}" for k in keys))
    t0 = time.time()
    for name, sc in variants:
        for s in a.sigma:
            b = bounds(sc, s)
            cells = " ".join(f"{b[k]:7.4f}{'*' if b[k] > TARGETS[k] else ' '}" for k in keys)
            print(f"{name:44s} {s:7.4f} {cells}")
    print(f"* the bound alone is above the target ({time.time() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
