"""Plain-text tables of parameters in the layout of the paper's Table 1."""

from __future__ import annotations

from typing import Sequence


def _num(x: float, digits: int) -> str:
    s = f"{x:.{digits}f}"
    return s[1:] if s.startswith("-") and s.lstrip("-0.") == "" else s  # no "-0.0000"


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
        lines.append(
            f"cameras: centre <= {c['max_centre_mm']:.3f} mm, "
            f"rotation <= {c['max_rotation_deg']:.4f} deg, "
            f"focal <= {c['max_focal_pct']:.3f} %"
        )
        if "max_model_error_px" in c:
            wf = c.get("world_frame", {})
            lines.append(
                f"camera model error <= {c['max_model_error_px']:.4f} px RMS "
                f"({c['max_model_error_max_px']:.4f} px max) over the image; world frame "
                f"{wf.get('origin_mm', float('nan')):.4f} mm, "
                f"{wf.get('rotation_deg', float('nan')):.4f} deg"
            )
    if "reconstruction" in ev and ev["reconstruction"].get("rms_mm") is not None:
        r = ev["reconstruction"]
        lines.append(
            f"reconstruction: RMS {r['rms_mm']:.4f} mm, max {r['max_mm']:.4f} mm, "
            f"{r['misses']} misses, {r['mislabels']} mislabels"
        )
    for method, entry in ev.get("calibration", {}).items():
        e = entry["errors"]
        lines.append(
            f"calibration {method}: max point error {e['max_point_mm']:.4f} mm, "
            f"max axis error {e['max_axis_deg']:.5f} deg"
        )
        v = entry.get("validation")
        if v and "nominal" in v and "calibrated" in v:
            n, c = v["nominal"], v["calibrated"]
            lines.append(
                f"  validation pose error (RMS): nominal model {n['position_mm']['rms']:.4f} mm "
                f"{n['orientation_deg']['rms']:.5f} deg -> calibrated "
                f"{c['position_mm']['rms']:.4f} mm "
                f"{c['orientation_deg']['rms']:.5f} deg"
            )
    return "\n".join(lines) or "nothing to evaluate yet"


def _rows_of(params: dict) -> list[tuple[str, list[float]]]:
    """(row name, values) in Table 1 order; vectors as lists, scalars as 1-lists."""
    rows = []
    for key in ("s_p", "s_r", "A", "S"):
        for i, v in enumerate(params[key], start=1):
            rows.append((f"{key}{i}", list(v)))
    for i, v in enumerate(params["l"], start=1):
        rows.append((f"l{i}", [v]))
    rows += [
        ("r_p", [params["r_p"]]),
        ("alpha", [params["alpha_deg"]]),
        ("beta", [params["beta_deg"]]),
    ]
    return rows


def _cell(v: Sequence[float], digits: int) -> str:
    """Scalars bare, vectors bracketed."""
    return _num(v[0], digits) if len(v) == 1 else _vec(v, digits)


def table1_comparison(
    paper: dict, truth: dict, methods: dict[str, dict], digits: int = 4
) -> list[list[str]]:
    """Rows [parameter, paper, truth, <method>..., <method> error...] as strings.

    The error columns are estimate - truth (vector components), with +- the
    method's standard error where it reports one.
    """
    head = (
        ["parameter", "paper (Table 1)", "truth"]
        + [f"{m}" for m in methods]
        + [f"{m} - truth" for m in methods]
    )
    out = [head]
    t_rows = _rows_of(truth)
    p_rows = dict(_rows_of(paper))
    m_rows = {m: dict(_rows_of(p)) for m, p in methods.items()}
    se_rows = {
        m: dict(_rows_of(p["standard_errors"])) if "standard_errors" in p else {}
        for m, p in methods.items()
    }
    for name, tv in t_rows:
        row = [name, _cell(p_rows[name], digits), _cell(tv, digits)]
        row += [_cell(m_rows[m][name], digits) for m in methods]
        for m in methods:
            err = [a - b for a, b in zip(m_rows[m][name], tv)]
            se = se_rows[m].get(name)
            s = _cell(err, digits)
            if se is not None:
                s += " +- " + _cell(se, digits)
            row.append(s)
        out.append(row)
    return out


def parameters_table(design: dict, methods: dict[str, dict], digits: int = 4) -> list[list[str]]:
    """Rows [parameter, design, <method> (+- SE)...] as strings: the calibration without a truth
    (a real rig's run), beside the nominal model's values."""
    out = [["parameter", "design (nominal)"] + list(methods)]
    m_rows = {m: dict(_rows_of(p)) for m, p in methods.items()}
    se_rows = {
        m: dict(_rows_of(p["standard_errors"])) if "standard_errors" in p else {}
        for m, p in methods.items()
    }
    for name, dv in _rows_of(design):
        row = [name, _cell(dv, digits)]
        for m in methods:
            s = _cell(m_rows[m][name], digits)
            if se_rows[m].get(name) is not None:
                s += " +- " + _cell(se_rows[m][name], digits)
            row.append(s)
        out.append(row)
    return out


def format_grid(rows: list[list[str]]) -> str:
    """Plain-text table with aligned columns."""
    w = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w[i]) for i, c in enumerate(r)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * x for x in w))
    return "\n".join(lines)


def markdown_grid(rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    lines += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    return "\n".join(lines)
