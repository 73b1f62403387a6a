"""The figures of a study: per-draw summaries (draw-<k>/result.json), STUDY/study.json
and STUDY/report.html.

Per draw (``summarise_draw``, from the draw's own result files and its truth):
- parameter errors of each method, signed per scalar (estimate - truth): points
  A, S per component and l, r_p in mm; unit vectors s_p, s_r as angles in deg;
- ML standard errors of the same scalars and the normalised errors
  (error / SE) of the first-order point parameters (A, S, l, r_p);
- validation before (nominal model) and after calibration: position RMS (mm)
  and orientation RMS (deg), against the true world-frame poses where the
  evaluation has them (``validation_truth``), else against the measured poses;
- camera calibration errors per camera (centre mm, rotation deg, focal %).

Across draws (``write_study``): distributions of those, the yield (share of
successful draws whose calibrated validation RMS is within --spec, with a
Wilson 95 % interval), the task costs, and the failed draws with their reasons.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from prs_mocap.common.io import read_json, write_json
from prs_mocap.common.stats import wilson

POINT_KEYS = ("A", "S")  # 3x3: per joint, x y z (mm)
METHODS = ("ml", "paper")


def _point_errors(params: dict, truth: dict) -> dict[str, float]:
    """Signed errors (mm) of the point parameters, one scalar per name (A1x, ..., l3, r_p)."""
    out = {}
    for k in POINT_KEYS:
        d = np.asarray(params[k], float) - np.asarray(truth[k], float)
        for i in range(3):
            for j, ax in enumerate("xyz"):
                out[f"{k}{i + 1}{ax}"] = float(d[i, j])
    for i, v in enumerate(np.asarray(params["l"], float) - np.asarray(truth["l"], float)):
        out[f"l{i + 1}"] = float(v)
    out["r_p"] = float(params["r_p"] - truth["r_p"])
    return out


def _point_se(se: dict) -> dict[str, float]:
    out = {}
    for k in POINT_KEYS:
        for i in range(3):
            for j, ax in enumerate("xyz"):
                out[f"{k}{i + 1}{ax}"] = float(se[k][i][j])
    for i in range(3):
        out[f"l{i + 1}"] = float(se["l"][i])
    out["r_p"] = float(se["r_p"])
    return out


def _validation(entry: dict, params: dict) -> dict | None:
    """{"against", "nominal": {position_rms_mm, orientation_rms_deg}, "calibrated": {...}}."""
    vt = entry.get("validation_truth")
    if vt and "nominal" in vt and "calibrated" in vt:
        return {
            "against": "true poses (world frame)",
            **{
                m: {
                    "position_rms_mm": vt[m]["position_rms_mm"],
                    "orientation_rms_deg": vt[m]["orientation_rms_deg"],
                }
                for m in ("nominal", "calibrated")
            },
        }
    v = entry.get("validation") or params.get("validation")
    if v and "nominal" in v and "calibrated" in v:
        return {
            "against": "measured poses (model frame)",
            **{
                m: {
                    "position_rms_mm": v[m]["position_mm"]["rms"],
                    "orientation_rms_deg": v[m]["orientation_deg"]["rms"],
                }
                for m in ("nominal", "calibrated")
            },
        }
    return None


def within_spec(val: dict | None, spec: dict | None) -> bool | None:
    """Whether the calibrated validation RMS meets every limit of spec (None: not judged)."""
    if val is None or not spec:
        return None
    cal = val["calibrated"]
    ok = True
    if spec.get("position_mm") is not None:
        ok &= cal["position_rms_mm"] is not None and cal["position_rms_mm"] <= spec["position_mm"]
    if spec.get("orientation_deg") is not None:
        ok &= (
            cal["orientation_rms_deg"] is not None
            and cal["orientation_rms_deg"] <= spec["orientation_deg"]
        )
    return bool(ok)


def summarise_draw(run: Path) -> dict:
    """The figures of one finished draw (RUN = STUDY/draw-<k>); see the module docstring.
    The yield is judged across draws (``aggregate``), against the --spec of that invocation."""
    res = run / "results"
    ev = read_json(res / "evaluation.json", "evaluation")
    truth = read_json(run / "truth" / "parameters.json", "truth parameters")
    out: dict = {"methods": {}}
    for m in METHODS:
        pf = res / f"parameters_{m}.json"
        if not pf.exists():
            continue
        params = read_json(pf, "parameters")
        entry = ev.get("calibration", {}).get(m, {})
        errs = entry.get("errors", {})
        rec: dict = {
            "point_errors_mm": _point_errors(params, truth),
            "s_p_deg": errs.get("s_p_deg"),
            "s_r_deg": errs.get("s_r_deg"),
            "max_point_mm": errs.get("max_point_mm"),
            "max_axis_deg": errs.get("max_axis_deg"),
            "validation": _validation(entry, params),
        }
        if "standard_errors" in params:
            se = _point_se(params["standard_errors"])
            rec["point_se_mm"] = se
            rec["normalised_point_errors"] = {
                k: rec["point_errors_mm"][k] / s for k, s in se.items() if s > 0
            }
        if "normalised_error" in entry:
            rec["normalised_error"] = entry["normalised_error"]
        out["methods"][m] = rec
    cams = ev.get("cameras", {}).get("per_camera")
    if cams:
        out["cameras"] = cams
    rec_ev = ev.get("reconstruction", {})
    out["reconstruction"] = {k: rec_ev.get(k) for k in ("rms_mm", "max_mm", "misses", "mislabels")}
    tp = res / "timings.json"
    if tp.exists():
        out["timings_s"] = read_json(tp)
    return out


# ------------------------------------------------------------------ across draws


def _stats(v) -> dict:
    a = np.asarray([x for x in v if x is not None and math.isfinite(x)], float)
    if a.size == 0:
        return {"n": 0}
    return {
        "n": int(a.size),
        "mean": float(a.mean()),
        "rms": float(np.sqrt(np.mean(a**2))),
        "median": float(np.median(a)),
        "p95": float(np.percentile(a, 95)),
        "max": float(a.max()),
        "min": float(a.min()),
    }


def _group(name: str) -> str:
    """Parameter group of a point-error name: A1x -> A, S2z -> S, l3 -> l, r_p -> r_p."""
    return name if name == "r_p" else name[0]


def _z_stats(z: list[float]) -> dict:
    """RMS, max |z|, count and share within 2 of normalised errors (N(0, 1) if the SEs are
    right)."""
    za = np.abs(np.asarray(z, float))
    return {
        "rms": float(np.sqrt(np.mean(za**2))),
        "max_abs": float(za.max()),
        "n": int(za.size),
        "share_within_2": float(np.mean(za <= 2.0)),
    }


def aggregate(draws: list[dict], spec: dict | None) -> dict:
    ok = [d for d in draws if d.get("status") == "ok"]
    agg: dict = {"methods": {}}
    for m in METHODS:
        rows = [d["methods"][m] for d in ok if m in d.get("methods", {})]
        if not rows:
            continue
        names = list(rows[0]["point_errors_mm"])
        a: dict = {
            "n": len(rows),
            "point_errors_mm": {k: _stats([r["point_errors_mm"][k] for r in rows]) for k in names},
            "max_point_mm": _stats([r["max_point_mm"] for r in rows]),
            "max_axis_deg": _stats([r["max_axis_deg"] for r in rows]),
        }
        if all("point_se_mm" in r for r in rows):
            a["point_se_mm"] = {k: _stats([r["point_se_mm"][k] for r in rows]) for k in names}
            z = [(k, v) for r in rows for k, v in r["normalised_point_errors"].items()]
            a["normalised_point_errors"] = {
                **_z_stats([v for _, v in z]),
                "by_group": {
                    g: _z_stats([v for k, v in z if _group(k) == g])
                    for g in dict.fromkeys(_group(k) for k, _ in z)
                },
            }
            # per parameter over draws: RMS error against RMS predicted SE (calibrated error bars?)
            a["error_over_se"] = {
                k: a["point_errors_mm"][k]["rms"] / a["point_se_mm"][k]["rms"]
                for k in names
                if a["point_se_mm"][k].get("rms")
            }
        vals = [r["validation"] for r in rows if r["validation"]]
        if vals:
            a["validation"] = {
                "against": sorted({v["against"] for v in vals}),
                **{
                    f"{stage}_{q}": _stats([v[stage][q] for v in vals])
                    for stage in ("nominal", "calibrated")
                    for q in ("position_rms_mm", "orientation_rms_deg")
                },
            }
        judged = [j for j in (within_spec(r["validation"], spec) for r in rows) if j is not None]
        if judged:
            k = sum(judged)
            a["yield"] = {
                "spec": spec,
                "within": k,
                "judged": len(judged),
                "share": k / len(judged),
                "wilson95": wilson(k, len(judged)),
            }
        agg["methods"][m] = a
    cams = [d["cameras"] for d in ok if d.get("cameras")]
    if cams:
        names = sorted({c for d in cams for c in d})
        agg["cameras"] = {
            q: {c: _stats([d[c][q] for d in cams if c in d]) for c in names}
            for q in ("centre_mm", "rotation_deg", "focal_pct", "principal_px")
        }
        agg["cameras"]["max_centre_mm_per_draw"] = _stats(
            [max(v["centre_mm"] for v in d.values()) for d in cams]
        )
    return agg


def task_costs(draws: list[dict]) -> dict:
    """Render and analysis task times (s) over the draws that ran in this or an earlier
    invocation."""
    tasks = [t for d in draws for t in d.get("tasks", []) if t.get("images")]
    out: dict = {"render_tasks": len(tasks)}
    if tasks:
        sec = np.array([t["seconds"] for t in tasks])
        img = np.array([t["images_s"] for t in tasks])
        start = np.array([t["start_s"] for t in tasks])
        out.update(
            {
                "render_task_s": _stats(sec),
                "images_per_task": _stats([t["images"] for t in tasks]),
                "render_total_s": float(sec.sum()),
                "images_total_s": float(img.sum()),
                "start_total_s": float(start.sum()),
                "setup_total_s": float((sec - img - start).sum()),
                "share_starting_renderer": float(start.sum() / sec.sum()),
                "render_cpu_total_s": float(sum(t.get("cpu_s", 0.0) for t in tasks)),
                "share_outside_images": float((sec - img).sum() / sec.sum()),
            }
        )
    an = [d["analysis_s"] for d in draws if d.get("status") == "ok" and "analysis_s" in d]
    if an:
        out["analysis_task_s"] = _stats(an)
        out["analysis_cpu_s"] = _stats(
            [
                d.get("analysis_cpu_s")
                for d in draws
                if d.get("status") == "ok" and "analysis_s" in d
            ]
        )
    return out


def write_study(
    out: Path,
    rows: list[tuple[int, int, Path]],
    errors: dict[int, str],
    config: dict,
    spec: dict | None,
    wall_s: float,
) -> dict:
    """STUDY/study.json and STUDY/report.html from every draw's result.json; returns study.json."""
    draws = []
    for k, seed, run in rows:
        f = run / "result.json"
        if f.exists():
            draws.append({**read_json(f, "draw result"), "draw": k})
        else:
            draws.append(
                {
                    "draw": k,
                    "seed": seed,
                    "status": "error",
                    "reason": errors.get(k, "not finished (rerun the study to finish it)"),
                }
            )
    counts = {s: sum(d["status"] == s for d in draws) for s in ("ok", "failed", "error")}
    study = {
        "config": config,
        "counts": counts,
        "wall_s_this_invocation": round(wall_s, 2),
        "summary": aggregate(draws, spec),
        "task_costs": task_costs(draws),
        "failures": [
            {k: d.get(k) for k in ("draw", "seed", "status", "stage", "reason")}
            for d in draws
            if d["status"] != "ok"
        ],
        "draws": draws,
    }
    write_json(out / "study.json", study)
    build_report(out, study)
    return study


# ------------------------------------------------------------------ text and HTML


def _f(x, fmt=".4f") -> str:
    return "-" if x is None else format(x, fmt)


def _rms_over(stats: list[dict]) -> float | None:
    """RMS over several _stats records (each an RMS over n values), weighted by n."""
    n = sum(x.get("n", 0) for x in stats)
    return math.sqrt(sum(x["rms"] ** 2 * x["n"] for x in stats if x.get("n")) / n) if n else None


def format_headline(study: dict) -> str:
    c = study["counts"]
    lines = [f"draws: {c['ok']} ok, {c['failed']} failed, {c['error']} errors"]
    for m, a in study["summary"].get("methods", {}).items():
        lines.append(
            f"{m}: max point error over draws median {_f(a['max_point_mm'].get('median'))} mm, "
            f"max {_f(a['max_point_mm'].get('max'))} mm; max axis error median "
            f"{_f(a['max_axis_deg'].get('median'))} deg"
        )
        if "normalised_point_errors" in a:
            z = a["normalised_point_errors"]
            lines.append(
                f"    normalised errors (A, S, l, r_p): RMS {z['rms']:.2f}, "
                f"max |z| {z['max_abs']:.2f}, "
                f"{100 * z['share_within_2']:.0f} % within 2 (n {z['n']})"
            )
            if "by_group" in z:
                lines.append(
                    "    normalised error RMS by group: "
                    + ", ".join(
                        f"{g} {x['rms']:.2f} (max {x['max_abs']:.2f}, n {x['n']})"
                        for g, x in z["by_group"].items()
                    )
                )
        v = a.get("validation")
        if v:
            lines.append(
                f"    validation ({', '.join(v['against'])}) position RMS median: nominal "
                f"{_f(v['nominal_position_rms_mm'].get('median'))} mm -> calibrated "
                f"{_f(v['calibrated_position_rms_mm'].get('median'))} mm; orientation "
                f"{_f(v['nominal_orientation_rms_deg'].get('median'))} -> "
                f"{_f(v['calibrated_orientation_rms_deg'].get('median'))} deg"
            )
        y = a.get("yield")
        if y:
            lo, hi = y["wilson95"]
            lines.append(
                f"    yield: {y['within']}/{y['judged']} = {100 * y['share']:.0f} % within spec "
                f"{y['spec']} (95 % interval {100 * lo:.0f}-{100 * hi:.0f} %)"
            )
    cam = study["summary"].get("cameras")
    if cam:
        s = cam["max_centre_mm_per_draw"]
        lines.append(
            f"cameras: worst centre error per draw median {_f(s.get('median'), '.3f')} mm, "
            f"max {_f(s.get('max'), '.3f')} mm"
        )
        spread = {
            q: _rms_over([x for x in cam.get(q, {}).values()])
            for q in ("centre_mm", "rotation_deg", "focal_pct", "principal_px")
        }
        if all(v is not None for v in spread.values()):
            lines.append(
                f"cameras: spread of the calibration (RMS over cameras and draws): centre "
                f"{spread['centre_mm']:.3f} mm, rotation {spread['rotation_deg']:.4f} deg, focal "
                f"{spread['focal_pct']:.4f} %, principal point {spread['principal_px']:.3f} px"
            )
    for f in study["failures"]:
        lines.append(
            f"draw {f['draw']} (seed {f['seed']}) {f['status']}: "
            f"{f.get('stage') or ''} {f['reason']}"
        )
    return "\n".join(lines)


def build_report(out: Path, study: dict) -> Path:
    """STUDY/report.html (reports/study_page.py) of a study.json's contents."""
    from prs_mocap.reports.study_page import study_page

    return study_page(out, study).write(out / "report.html")


def rebuild_report(out: Path, pdf: bool = False) -> Path:
    """STUDY/report.html again from STUDY/study.json (``prs-mocap report STUDY``); with
    ``pdf`` also STUDY/report.pdf, printed by headless Chromium."""
    path = build_report(out, read_json(out / "study.json", "study"))
    if pdf:
        from prs_mocap.reports.page import print_pdf

        print_pdf(path, path.with_suffix(".pdf"))
    return path
