"""The plotly figures of a study's report, from STUDY/study.json's draws (the successful
ones, ``ok``) and summary: normalised errors against N(0, 1), the yield with its Wilson
interval, each draw's calibrated validation against the spec, parameter errors against
the ML standard errors, validation before and after calibration, the cameras' spread."""

from __future__ import annotations

import math

import numpy as np

COLOURS = {"ml": "#2f6fb0", "paper": "#e8730c"}
NAMES = {"ml": "ML", "paper": "paper's method"}
Z_GROUPS = ("A", "S", "l", "r_p")


def _group(name: str) -> str:
    return name if name == "r_p" else name[0]


def _axis(title: str, **kw) -> dict:
    return {"title": {"text": title}, "gridcolor": "#e3e6ea", "zeroline": False, **kw}


def _base(height: int, **kw) -> dict:
    return {
        "height": height,
        "margin": {"l": 60, "r": 20, "t": 20, "b": 50},
        "plot_bgcolor": "#fbfbfc",
        "legend": {"font": {"size": 11}},
        **kw,
    }


def z_histogram(ok: list[dict]) -> dict | None:
    """Normalised ML errors (error / SE of A, S, l, r_p over every draw) as a density
    histogram beside the N(0, 1) density; each group as its own (hidden) histogram too."""
    z = [
        (k, v)
        for d in ok
        for k, v in d["methods"].get("ml", {}).get("normalised_point_errors", {}).items()
    ]
    if not z:
        return None
    vals = np.array([v for _, v in z])
    top = max(4.0, math.ceil(np.abs(vals).max() * 2) / 2)
    bins = {"start": -top, "end": top, "size": 0.5 if len(vals) < 400 else 0.25}
    data = [
        {
            "type": "histogram", "x": vals.round(4).tolist(), "histnorm": "probability density",
            "xbins": bins, "name": f"all (n = {len(vals)})", "marker": {"color": "#2f6fb0"},
            "opacity": 0.65,
        }
    ]
    for g in Z_GROUPS:
        gv = [round(v, 4) for k, v in z if _group(k) == g]
        if gv:
            data.append(
                {
                    "type": "histogram", "x": gv, "histnorm": "probability density",
                    "xbins": bins, "name": f"{g} (n = {len(gv)})", "visible": "legendonly",
                    "opacity": 0.55,
                }
            )
    t = np.linspace(-top, top, 241)
    pdf = np.exp(-t * t / 2) / math.sqrt(2 * math.pi)
    data.append(
        {
            "type": "scatter", "mode": "lines", "x": t.round(3).tolist(),
            "y": pdf.round(5).tolist(), "name": "N(0, 1)", "line": {"color": "#111", "width": 2},
        }
    )
    layout = _base(360, barmode="overlay")
    layout["xaxis"] = _axis("ML (estimate - truth) / SE")
    layout["yaxis"] = _axis("density")
    return {"data": data, "layout": layout}


def yield_figure(summary: dict) -> dict | None:
    """Each method's yield (share of judged draws within the spec) with its Wilson 95 %
    interval, in %."""
    rows = [(m, a["yield"]) for m, a in summary.get("methods", {}).items() if a.get("yield")]
    if not rows:
        return None
    data = []
    for m, y in rows:
        lo, hi = y["wilson95"]
        s = y["share"]
        data.append(
            {
                "type": "scatter", "mode": "markers+text", "x": [100 * s], "y": [NAMES.get(m, m)],
                "text": [f"{y['within']}/{y['judged']} = {100 * s:.0f} %"],
                "textposition": "top center", "name": NAMES.get(m, m), "showlegend": False,
                "marker": {"size": 12, "color": COLOURS.get(m, "#555")},
                "error_x": {"type": "data", "symmetric": False, "array": [100 * (hi - s)],
                            "arrayminus": [100 * (s - lo)], "thickness": 2, "width": 8},
                "hovertext": [f"95 % Wilson interval {100 * lo:.0f} - {100 * hi:.0f} %"],
                "hoverinfo": "text",
            }
        )
    layout = _base(90 + 60 * len(rows))
    layout["xaxis"] = _axis("yield: draws within the spec (%), bars: 95 % interval",
                            range=[-2, 102])
    layout["yaxis"] = _axis("", automargin=True)
    return {"data": data, "layout": layout}


def spec_scatter(ok: list[dict], spec: dict | None) -> dict | None:
    """Each draw's calibrated validation RMS, position against orientation, per method,
    with the spec's box (inside it: within the spec)."""
    data = []
    for m in ("ml", "paper"):
        v = [(d, d["methods"][m]["validation"]) for d in ok]
        v = [(d, x) for d, x in v if x]
        if not v:
            continue
        data.append(
            {
                "type": "scatter", "mode": "markers", "name": NAMES[m],
                "x": [x["calibrated"]["position_rms_mm"] for _, x in v],
                "y": [x["calibrated"]["orientation_rms_deg"] for _, x in v],
                "hovertext": [f"draw {d['draw']} (seed {d['seed']})" for d, _ in v],
                "marker": {"size": 9, "color": COLOURS[m], "line": {"width": 1, "color": "#fff"}},
            }
        )
    if not data:
        return None
    layout = _base(380)
    layout["xaxis"] = _axis("calibrated validation position RMS (mm)", type="log")
    layout["yaxis"] = _axis("orientation RMS (deg)", type="log")
    if spec and spec.get("position_mm") and spec.get("orientation_deg"):
        # the box from a third of the smallest value shown: the log axes' range follows it
        x0 = min([spec["position_mm"]] + [v for t in data for v in t["x"] if v > 0]) / 3
        y0 = min([spec["orientation_deg"]] + [v for t in data for v in t["y"] if v > 0]) / 3
        layout["shapes"] = [
            {"type": "rect", "xref": "x", "yref": "y", "x0": x0, "y0": y0,
             "x1": spec["position_mm"], "y1": spec["orientation_deg"], "layer": "below",
             "fillcolor": "rgba(26,152,80,0.12)", "line": {"color": "#1a9850", "dash": "dash"}}
        ]
    return {"data": data, "layout": layout}


def parameter_errors(ok: list[dict]) -> dict | None:
    """Every draw's signed point-parameter errors (mm) per method, one dot per draw, with
    the ML +-2 SE band (RMS of the draws' SEs); the paper's method hidden at first (its
    errors are an order larger)."""
    first = next((d for d in ok if d.get("methods")), None)
    if first is None:
        return None
    names = list(next(iter(first["methods"].values()))["point_errors_mm"])
    x = np.arange(len(names))
    data = []
    se = [
        [d["methods"]["ml"]["point_se_mm"][k] for k in names]
        for d in ok
        if "point_se_mm" in d["methods"].get("ml", {})
    ]
    if se:
        s = np.sqrt(np.mean(np.square(se), axis=0))
        xs = np.repeat(x, 2) + np.tile([-0.45, 0.45], len(x))
        band = np.repeat(2 * s, 2)
        data.append(
            {
                "type": "scatter", "mode": "lines", "x": np.r_[xs, xs[::-1]].round(3).tolist(),
                "y": np.r_[band, -band[::-1]].round(5).tolist(), "fill": "toself",
                "fillcolor": "rgba(47,111,176,0.13)", "line": {"width": 0},
                "name": "ML +-2 SE (RMS over draws)", "hoverinfo": "skip",
            }
        )
    for off, m in ((-0.15, "ml"), (0.15, "paper")):
        rows = [(d, d["methods"][m]) for d in ok if m in d["methods"]]
        if not rows:
            continue
        e = np.array([[r["point_errors_mm"][k] for k in names] for _, r in rows])
        data.append(
            {
                "type": "scatter", "mode": "markers", "name": f"{NAMES[m]} error (a dot per draw)",
                "x": np.tile(x + off, len(rows)).round(3).tolist(),
                "y": e.ravel().round(5).tolist(),
                "hovertext": [f"draw {d['draw']}: {k}" for d, _ in rows for k in names],
                "marker": {"size": 5, "color": COLOURS[m], "opacity": 0.7},
                "visible": True if m == "ml" else "legendonly",
            }
        )
    layout = _base(400)
    layout["xaxis"] = _axis("", tickvals=x.tolist(), ticktext=names, tickangle=-90,
                            tickfont={"size": 10})
    layout["yaxis"] = _axis("estimate - truth (mm)")
    return {"data": data, "layout": layout}


def validation_lines(ok: list[dict], spec: dict | None) -> dict | None:
    """Validation RMS of the nominal and the calibrated model, a line per draw and method:
    position (left, mm) and orientation (right, deg), log scale, the spec dashed."""
    data, any_v = [], False
    for side, (q, lim) in enumerate((("position_rms_mm", "position_mm"),
                                     ("orientation_rms_deg", "orientation_deg"))):
        ax = "" if side == 0 else "2"
        for m in ("ml", "paper"):
            for j, d in enumerate(d for d in ok if d["methods"].get(m, {}).get("validation")):
                v = d["methods"][m]["validation"]
                any_v = True
                data.append(
                    {
                        "type": "scatter", "mode": "lines+markers", "x": ["nominal", "calibrated"],
                        "y": [v["nominal"][q], v["calibrated"][q]], "xaxis": f"x{ax}",
                        "yaxis": f"y{ax}", "name": NAMES[m], "legendgroup": m,
                        "showlegend": side == 0 and j == 0, "opacity": 0.6,
                        "line": {"color": COLOURS[m], "width": 1.5}, "marker": {"size": 5},
                        "hovertext": f"draw {d['draw']} (seed {d['seed']})", "hoverinfo": "text+y",
                    }
                )
    if not any_v:
        return None
    layout = _base(360)
    layout["xaxis"] = _axis("", domain=[0, 0.45])
    layout["xaxis2"] = _axis("", domain=[0.55, 1])
    layout["yaxis"] = _axis("validation position RMS (mm)", type="log")
    layout["yaxis2"] = _axis("validation orientation RMS (deg)", type="log", anchor="x2")
    shapes = []
    for ax, lim in (("", "position_mm"), ("2", "orientation_deg")):
        if spec and spec.get(lim) is not None:
            shapes.append({"type": "line", "xref": f"x{ax} domain", "yref": f"y{ax}", "x0": 0,
                           "x1": 1, "y0": spec[lim], "y1": spec[lim],
                           "line": {"color": "#d73027", "dash": "dash", "width": 1.5}})
    layout["shapes"] = shapes
    return {"data": data, "layout": layout}


def camera_boxes(ok: list[dict]) -> dict | None:
    """Per camera, the spread over the draws of its centre (mm) and rotation (deg) errors."""
    cams = [d["cameras"] for d in ok if d.get("cameras")]
    if not cams:
        return None
    names = sorted({c for d in cams for c in d})
    data = []
    for side, (q, unit) in enumerate((("centre_mm", "mm"), ("rotation_deg", "deg"))):
        ax = "" if side == 0 else "2"
        for c in names:
            data.append(
                {
                    "type": "box", "y": [d[c][q] for d in cams if c in d], "name": c,
                    "xaxis": f"x{ax}", "yaxis": f"y{ax}", "showlegend": False,
                    "boxpoints": "all", "jitter": 0.4, "pointpos": 0,
                    "marker": {"size": 4, "color": "#2f6fb0"}, "line": {"color": "#2f6fb0"},
                }
            )
    layout = _base(340)
    layout["xaxis"] = _axis("", domain=[0, 0.45])
    layout["xaxis2"] = _axis("", domain=[0.55, 1])
    layout["yaxis"] = _axis("camera centre error (mm)")
    layout["yaxis2"] = _axis("camera rotation error (deg)", anchor="x2")
    return {"data": data, "layout": layout}
