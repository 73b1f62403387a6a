"""Plain-text tables of parameters in the layout of the paper's Table 1."""
from __future__ import annotations

import json
from typing import Sequence


def _num(x: float, digits: int) -> str:
    s = f"{x:.{digits}f}"
    return s[1:] if s.startswith("-") and s.lstrip("-0.") == "" else s   # no "-0.0000"


def _vec(v: Sequence[float], digits: int) -> str:
    return "[" + " ".join(_num(x, digits) for x in v) + "]"


def parameter_rows(params: dict) -> list[tuple[str, str]]:
    """(name, value) rows in Table 1 order, unit vectors to 4 digits, points to 4."""
    rows = []
    for key, digits in (("s_p", 4), ("s_r", 4), ("A", 4), ("S", 4)):
        for i, v in enumerate(params[key], start=1):
            rows.append((f"{key}{i}", _vec(v, digits)))
    for i, v in enumerate(params["l"], start=1):
        rows.append((f"l{i}", f"{v:.4f}"))
    rows.append(("r_p", f"{params['r_p']:.4f}"))
    rows.append(("alpha", f"{params['alpha_deg']:.4f}"))
    rows.append(("beta", f"{params['beta_deg']:.4f}"))
    return rows


def format_parameters(params: dict) -> str:
    rows = parameter_rows(params)
    w = max(len(n) for n, _ in rows)
    return "\n".join(f"{n:<{w}}  {v}" for n, v in rows)


def format_evaluation(ev: dict) -> str:
    """Short text summary of an evaluation.json."""
    lines = []
    if "cameras" in ev:
        c = ev["cameras"]
        lines.append(f"cameras: centre <= {c['max_centre_mm']:.3f} mm, rotation <= {c['max_rotation_deg']:.4f} deg, "
                     f"focal <= {c['max_focal_pct']:.3f} %")
    if "reconstruction" in ev and ev["reconstruction"].get("rms_mm") is not None:
        r = ev["reconstruction"]
        lines.append(f"reconstruction: RMS {r['rms_mm']:.4f} mm, max {r['max_mm']:.4f} mm, "
                     f"{r['misses']} misses, {r['mislabels']} mislabels")
    for method, entry in ev.get("calibration", {}).items():
        e = entry["errors"]
        lines.append(f"calibration {method}: max point error {e['max_point_mm']:.4f} mm, "
                     f"max axis error {e['max_axis_deg']:.5f} deg")
        v = entry.get("validation")
        if v:
            lines.append(f"  validation: {json.dumps(v)[:300]}")
    return "\n".join(lines) or "nothing to evaluate yet"
