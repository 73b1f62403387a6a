"""Table 1 one row per component, for the HTML report: each parameter's scalars (s_p1 x,
y, z, ..., l1, r_p, alpha, beta) with the truth, the ML estimate and its standard error,
the paper's method, the paper's CAD value, the errors and error / SE, and the CSS class
of each cell by |error| / SE (reports/page.py ``z_class``).

Units: unit-vector components (s_p, s_r) are dimensionless, points and lengths mm,
angles deg.  error / SE is left out where the evaluation leaves it out
(reports/evaluation.py ``normalised_errors``): the component of s_p, s_r along
itself (second order) and A's y (zero by definition).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prs_mocap.reports.page import z_class

VECTORS = ("s_p", "s_r", "A", "S")
UNIT = {"s_p": "1", "s_r": "1", "A": "mm", "S": "mm", "l": "mm", "r_p": "mm"}
UNIT.update({"alpha": "deg", "beta": "deg"})


@dataclass(frozen=True)
class Component:
    """One scalar of Table 1: its row name, parameter key, index (i, j) and unit."""

    name: str
    key: str
    i: int | None
    j: int | None
    unit: str

    def of(self, params: dict) -> float | None:
        """This component's value in a parameters (or standard errors) dict."""
        key = {"alpha": "alpha_deg", "beta": "beta_deg"}.get(self.key, self.key)
        if key not in params:
            return None
        v = params[key]
        if self.i is not None:
            v = v[self.i]
        if self.j is not None:
            v = v[self.j]
        return float(v)


def components() -> list[Component]:
    """Every scalar of Table 1, in its order."""
    out = []
    for key in VECTORS:
        for i in range(3):
            for j, ax in enumerate("xyz"):
                out.append(Component(f"{key}{i + 1} {ax}", key, i, j, UNIT[key]))
    out += [Component(f"l{i + 1}", "l", i, None, "mm") for i in range(3)]
    out += [Component(n, n, None, None, UNIT[n]) for n in ("r_p", "alpha", "beta")]
    return out


def first_order(c: Component, truth: dict) -> bool:
    """Whether the component's error / SE is meaningful (the evaluation's rule)."""
    if c.key in ("s_p", "s_r"):
        return c.j != int(np.argmax(np.abs(np.asarray(truth[c.key][c.i], float))))
    return not (c.key == "A" and c.j == 1)


def _fmt(x: float | None, unit: str, signed: bool = False) -> str:
    """Unit vectors to 6 decimals (their errors are ~1e-5), mm and deg to 4."""
    if x is None:
        return "-"
    digits = 6 if unit == "1" else 4
    if abs(x) < 0.5 * 10.0**-digits:
        x = 0.0  # no "-0.0000"
    return f"{x:+.{digits}f}" if signed and x else f"{x:.{digits}f}"


def _z(z: float | None, digits: int) -> str:
    if z is None:
        return "-"
    return f"{z:+.{digits}f}" if abs(z) >= 0.5 * 10.0**-digits else f"{0:.{digits}f}"


def _se_fmt(x: float | None, unit: str) -> str:
    if x is None:
        return "-"
    return f"{x:.2e}" if unit == "1" else f"{x:.4f}"


def table1_rows(
    paper: dict, truth: dict, methods: dict[str, dict]
) -> tuple[list[list[str]], list[list[str]], list[str]]:
    """(rows, cell classes, row classes) of the component table: header, then one row per
    component.  ``methods``: {"ml": parameters, "paper": parameters}, either may be absent."""
    ml, pm = methods.get("ml"), methods.get("paper")
    head = ["parameter", "unit", "truth"]
    head += ["ML estimate", "ML - truth", "ML SE", "(ML - truth) / SE"] if ml else []
    head += ["paper's method", "paper - truth", "(paper - truth) / ML SE"] if pm else []
    head.append("paper (Table 1)")
    rows, classes, row_classes = [head], [], []
    se = (ml or {}).get("standard_errors") or {}
    for c in components():
        t, s = c.of(truth), c.of(se) if se else None
        judged = s is not None and s > 0 and first_order(c, truth)
        row, cls = [c.name, c.unit, _fmt(t, c.unit)], ["", "", ""]
        if ml:
            e = c.of(ml) - t
            z = e / s if judged else None
            row += [_fmt(c.of(ml), c.unit), _fmt(e, c.unit, True), _se_fmt(s, c.unit)]
            row.append(_z(z, 2))
            cls += ["", z_class(z), "", z_class(z)]
        if pm:
            e = c.of(pm) - t
            z = e / s if judged else None
            row += [_fmt(c.of(pm), c.unit), _fmt(e, c.unit, True)]
            row.append(_z(z, 1))
            cls += ["", z_class(z), z_class(z)]
        row.append(_fmt(c.of(paper), c.unit))
        cls.append("dim")
        rows.append(row)
        classes.append(cls)
        row_classes.append("first" if c.j in (None, 0) else "")
    return rows, classes, row_classes


def parameters_rows(design: dict, methods: dict[str, dict]) -> list[list[str]]:
    """Rows [parameter, unit, design, <method>, <method> SE ...] without a truth (a real
    rig's run): the calibration beside the nominal model's values, one row per component."""
    head = ["parameter", "unit", "design (nominal)"]
    for m in methods:
        head += [m, f"{m} SE"]
    rows = [head]
    for c in components():
        row = [c.name, c.unit, _fmt(c.of(design), c.unit)]
        for p in methods.values():
            se = p.get("standard_errors")
            row += [_fmt(c.of(p), c.unit), _se_fmt(c.of(se) if se else None, c.unit)]
        rows.append(row)
    return rows
