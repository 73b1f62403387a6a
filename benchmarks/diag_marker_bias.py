"""Diagnostic (evaluation side: reads RUN/truth): the reconstructed markers' error per
label over a run's captures, split into its mean (a bias common to the captures, which
no per-capture covariance holds) and its scatter, with the mean number of views.

A pose-dependent bias of a leg marker of 0.01 mm moves a revolute axis fitted to arcs
of ~31 deg by tenths of a millimetre, so this is where to look when the calibration is
more SEs off than its predictions allow (issue 14, session 8: leg 3 of the planned
as_built scene).

    PYTHONPATH=. .venv/bin/python benchmarks/diag_marker_bias.py RUN [--top 12] [--prefix leg] [--by-views]

--by-views splits each label by the set of cameras its point was triangulated from: a
bias that follows one view set is one camera's blob (session 9: cam5's view of leg3.1).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np


def label_errors(run: Path) -> dict[str, dict]:
    """{label: {"errors": (n, 3) mm, "views": (n,)}} over the run's reconstructed captures."""
    errs: dict[str, list] = defaultdict(list)
    views: dict[str, list] = defaultdict(list)
    sets: dict[str, list] = defaultdict(list)
    for f in sorted((run / "reconstruction").glob("*.json")):
        if f.name in ("masks.json", "cameras_used.json"):
            continue
        rec = json.loads(f.read_text())
        tp = run / "truth" / "markers" / f.name
        if not tp.exists():
            continue
        truth = json.loads(tp.read_text())["markers"]
        for lab, m in rec["markers"].items():
            if lab in truth:
                errs[lab].append(np.subtract(m["xyz"], truth[lab]))
                views[lab].append(m["n_views"])
                sets[lab].append(",".join(m.get("views", [])))
    return {
        lab: {"errors": np.array(e), "views": np.array(views[lab]), "sets": np.array(sets[lab])}
        for lab, e in errs.items()
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--top", type=int, default=12, help="labels shown, largest mean error first")
    ap.add_argument("--prefix", default="", help="only labels starting with this (e.g. leg3)")
    ap.add_argument("--by-views", action="store_true", help="one row per label and set of cameras")
    a = ap.parse_args(argv)
    groups = []
    for lab, d in label_errors(a.run).items():
        if not lab.startswith(a.prefix):
            continue
        if a.by_views:
            groups += [
                (
                    f"{lab} [{vs}]",
                    {"errors": d["errors"][d["sets"] == vs], "views": d["views"][d["sets"] == vs]},
                )
                for vs in sorted(set(d["sets"]))
            ]
        else:
            groups.append((lab, d))
    rows = []
    for lab, d in groups:
        e = d["errors"]
        mu = e.mean(0)
        sem = e.std(0, ddof=1) / np.sqrt(len(e)) if len(e) > 1 else np.full(3, np.nan)
        rows.append(
            (
                float(np.linalg.norm(mu)),
                lab,
                len(e),
                mu,
                sem,
                float(np.sqrt((e**2).sum(1).mean())),
                float(d["views"].mean()),
            )
        )
    w = max([14] + [len(r[1]) for r in rows])
    print(
        f"{'label':<{w}} {'n':>4}  {'mean error (mm)':<30} {'its SE':<26} {'rms mm':>7} {'views':>5}"
    )
    for norm, lab, n, mu, sem, rms, v in sorted(rows, key=lambda r: -r[0])[: a.top]:
        print(
            f"{lab:<{w}} {n:>4}  {np.array2string(mu, precision=4, sign='+'):<30} "
            f"{np.array2string(sem, precision=4):<26} {rms:>7.4f} {v:>5.1f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
