"""Where the ML fit's S_z and l errors come from: a vertical strain of the measured space.

For each finished run (a `prs-mocap run` folder, or every draw-<k> of a
`prs-mocap study` folder) it fits the labelled markers' z error (reconstructed
minus truth, world frame, Phase I/II captures) as a line in the true height z:
slope (um/m: the camera system's vertical scale error, which the flat L-frame
cannot see) and offset at z = 0 (the world frame's height error), and prints them
beside the ML errors of the joint heights S_z (mean of the three) and of the leg
lengths l, with the mean z error of each body's markers.  Evaluation only: it
reads RUN/truth.

    python benchmarks/diag_vertical_strain.py RUN_OR_STUDY [...]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

BODIES = ("platform", "leg", "carriage", "rail")


def runs_of(path: Path) -> list[Path]:
    if (path / "results").is_dir():
        return [path]
    draws = [p for p in path.glob("draw-*") if (p / "results" / "parameters_ml.json").exists()]
    return sorted(draws, key=lambda p: int(p.name.split("-")[1]))


def strain(run: Path) -> dict:
    E, T, B = [], [], []
    for f in sorted((run / "reconstruction").glob("phase*.json")):
        rec = json.loads(f.read_text())
        truth = json.loads((run / "truth" / "markers" / f.name).read_text())["markers"]
        for lab, m in rec["markers"].items():
            if lab in truth:
                E.append(m["xyz"])
                T.append(truth[lab])
                B.append(lab.split(".")[0].rstrip("0123456789"))
    E, T, B = np.array(E), np.array(T), np.array(B)
    dz = E[:, 2] - T[:, 2]
    slope, offset = np.linalg.lstsq(np.c_[T[:, 2], np.ones(len(T))], dz, rcond=None)[0]
    ml = json.loads((run / "results" / "parameters_ml.json").read_text())
    tr = json.loads((run / "truth" / "parameters.json").read_text())
    return {
        "slope_um_per_m": slope * 1e6,
        "offset_mm": offset,
        "S_z_mm": float(np.mean([ml["S"][i][2] - tr["S"][i][2] for i in range(3)])),
        "l_mm": float(np.mean([ml["l"][i] - tr["l"][i] for i in range(3)])),
        "S_z_se_mm": float(np.mean([ml["standard_errors"]["S"][i][2] for i in range(3)])),
        "body_dz_mm": {b: float(dz[B == b].mean()) for b in BODIES if np.any(B == b)},
    }


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__)
        return 2
    rows = [(run, strain(run)) for a in argv for run in runs_of(Path(a))]
    print(
        f"{'run':<28}{'slope um/m':>11}{'z0 mm':>9}{'S_z err':>9}{'(SE)':>8}{'l err':>9}   mean z error by body (mm)"
    )
    for run, s in rows:
        bodies = " ".join(f"{b} {v:+.4f}" for b, v in s["body_dz_mm"].items())
        print(
            f"{str(run)[-28:]:<28}{s['slope_um_per_m']:+11.1f}{s['offset_mm']:+9.4f}{s['S_z_mm']:+9.4f}"
            f"{s['S_z_se_mm']:8.4f}{s['l_mm']:+9.4f}   {bodies}"
        )
    k = np.array([s["slope_um_per_m"] for _, s in rows])
    sz = np.array([s["S_z_mm"] for _, s in rows])
    print(
        f"{len(rows)} runs: slope mean {k.mean():+.1f} sd {k.std():.1f} um/m; z0 mean "
        f"{np.mean([s['offset_mm'] for _, s in rows]):+.4f} mm; S_z error sd {sz.std():.4f} mm"
    )
    if len(rows) > 2:
        c = np.corrcoef(k, sz)[0, 1]
        print(f"correlation of the slope with the S_z error: {c:+.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
