"""Diagnostic (design side only): is what all captures share a floor of a quantity's SE?

For a scene, the planner's model (planning/prediction.py) at plans of growing size,
the paper-style core plus N seeded candidate poses spread over the workspace
(planning/design.py candidates): the predicted SE of the markers' part, of the
view biases' part and of the whole shared part (cameras and view biases) of a few
quantities.  A part that does not fall with N is a floor no plan of this kind lowers.

    PYTHONPATH=. .venv/bin/python benchmarks/diag_shared_floor.py [SCENE] [--leg N]

Session 10, scenes/as_built.toml with 4 leg markers: A_3's shared part 0.078, 0.104,
0.113, 0.111 mm at 12, 62, 162, 312 captures (the markers' part 0.262 -> 0.067).
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from prs_mocap.planning.design import candidates, core_captures  # noqa: E402
from prs_mocap.planning.prediction import Setup, camera_cov_term, covariance, se_of  # noqa: E402
from prs_mocap.rig.scene import load_scene  # noqa: E402

QUANTITIES = ("A_2", "A_3", "l_2", "s_r_3", "pose_position")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scene", nargs="?", default="scenes/as_built.toml")
    ap.add_argument("--leg", type=int, default=4, help="leg markers")
    ap.add_argument(
        "--sizes", type=int, nargs="*", default=[0, 50, 150, 300], help="candidates added"
    )
    a = ap.parse_args(argv)
    sc = load_scene(a.scene)
    sc = dc.replace(sc, markers=dc.replace(sc.markers, leg=a.leg))
    s = Setup.from_scene(sc)
    qc = np.array([c.q for c in core_captures(sc, s.design)])
    cand = candidates(sc, s.design, max(a.sizes + [1]))
    order = np.random.default_rng(0).permutation(len(cand))
    print(
        f"{a.scene}, {a.leg} leg markers: predicted SE (mm, deg) of the markers' part / the view biases' "
        f"part / the shared part (cameras and view biases)"
    )
    for n in a.sizes:
        q = np.concatenate([qc, cand[order[:n]]]) if n else qc
        Jc, prob = s.capture_jacobians(q)
        rows = s.quantity_rows(prob)
        cov = covariance(np.einsum("cri,crj->ij", Jc, Jc))
        M = np.einsum("cri,crk->ik", Jc, s.capture_camera_sensitivities(q))
        sm = se_of(cov, rows)
        sb = se_of(camera_cov_term(cov, M, s.common_covariance(cameras=False)), rows)
        sh = se_of(camera_cov_term(cov, M, s.common_covariance()), rows)
        print(
            f"{len(q):4d} captures: "
            + "  ".join(f"{k} {sm[k]:.4f}/{sb[k]:.4f}/{sh[k]:.4f}" for k in QUANTITIES)
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
