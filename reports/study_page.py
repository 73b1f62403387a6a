"""A study's HTML page (reports/page.py's template) from STUDY/study.json: headline
numbers, the summary (studies/results.py ``format_headline``), the yield with its
interval, the normalised errors against N(0, 1), what to tighten (where study.json has
``contributions``), the distributions across draws, the table of draws (each draw's
figures, a link to its own report) and the task costs."""

from __future__ import annotations

import html
import json
from pathlib import Path

from prs_mocap.reports import study_figures as sf
from prs_mocap.reports.page import Html, Page, z_class, z_key
from prs_mocap.studies.results import _f, format_headline, within_spec


def study_command(study: dict, out: Path) -> str:
    """The command line that makes the study (its config's options that differ from the
    defaults); ``prs-mocap report STUDY`` rebuilds the page from study.json."""
    c = study["config"]
    cmd = f"prs-mocap study {c['scene']} --draws {c['draws']} --out {out}"
    spec = c.get("spec") or {}
    if spec:
        cmd += f" --spec {spec.get('position_mm'):g}mm,{spec.get('orientation_deg'):g}deg"
    if c.get("samples"):
        cmd += f" --samples {c['samples']}"
    if c.get("warm") is False:
        cmd += " --cold"
    return cmd


def _cards(study: dict) -> list[tuple[str, str, str]]:
    c = study["counts"]
    cards = [("draws: ok / failed / errors", f"{c['ok']} / {c['failed']} / {c['error']}", "")]
    ml = study["summary"].get("methods", {}).get("ml", {})
    if ml.get("max_point_mm", {}).get("n"):
        cards.append(("ML max point error, median over draws",
                      f"{ml['max_point_mm']['median']:.3f} mm", ""))
    z = ml.get("normalised_point_errors")
    if z:
        cards.append((f"ML error / SE: RMS over {z['n']}", f"{z['rms']:.2f}", z_class(z["rms"])))
        cards.append(("share of |error / SE| <= 2", f"{100 * z['share_within_2']:.0f} %", ""))
    y = ml.get("yield")
    if y:
        lo, hi = y["wilson95"]
        cards.append((f"ML yield (95 % interval {100 * lo:.0f} - {100 * hi:.0f} %)",
                      f"{y['within']}/{y['judged']} = {100 * y['share']:.0f} %", ""))
    v = ml.get("validation")
    if v and v["calibrated_position_rms_mm"].get("n"):
        cards.append(("ML validation position RMS, median: nominal -> calibrated",
                      f"{v['nominal_position_rms_mm']['median']:.3f} -> "
                      f"{v['calibrated_position_rms_mm']['median']:.3f} mm", ""))
    return cards


def _cell(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, float)):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)) and all(isinstance(x, (int, float)) for x in v):
        return ", ".join(f"{x:.4g}" for x in v)
    return v if isinstance(v, str) else json.dumps(v, separators=(", ", ": "))


def contributions_rows(c) -> tuple[list[list[str]] | None, list[str]]:
    """(rows, notes) of study.json's ``contributions`` whatever its layout: a mapping of
    records (a row each, their keys the columns), a list of records, or a mapping of
    values; text entries of a mapping become notes."""
    if isinstance(c, dict):
        notes = [f"{k}: {v}" for k, v in c.items() if isinstance(v, str)]
        items = {k: v for k, v in c.items() if not isinstance(v, str)}
        if items and all(isinstance(v, dict) for v in items.values()):
            cols = list(dict.fromkeys(k for v in items.values() for k in v))
            rows = [["", *cols]] + [[str(k), *(_cell(v.get(x)) for x in cols)]
                                    for k, v in items.items()]
            return rows, notes
        return ([["source", "value"]] + [[str(k), _cell(v)] for k, v in items.items()]
                if items else None), notes
    if isinstance(c, list) and c and all(isinstance(v, dict) for v in c):
        cols = list(dict.fromkeys(k for v in c for k in v))
        return [cols] + [[_cell(v.get(x)) for x in cols] for v in c], []
    return None, [f"contributions: {_cell(c)}"]


def draws_table(study: dict, out: Path) -> tuple[list[list[str]], list[list[str]]]:
    """(rows, cell classes) of the table of draws: a row per draw with its figures."""
    spec = study["config"].get("spec")
    head = ["draw", "seed", "status", "ML max point (mm)", "paper max point (mm)",
            "ML error / SE RMS", "ML max |error / SE|", "ML validation (mm): nominal",
            "calibrated", "calibrated (deg)", "within spec", "worst camera centre (mm)",
            "reconstruction RMS (mm)", "report", "reason"]
    rows, classes = [head], []
    for d in study["draws"]:
        ms = d.get("methods", {})
        ml = ms.get("ml") or {}
        v, z = ml.get("validation"), ml.get("normalised_error") or {}
        ok = within_spec(v, spec)
        status = d["status"] if d["status"] == "ok" else f"{d['status']} ({d.get('stage') or '?'})"
        cams = d.get("cameras") or {}
        worst = max((c["centre_mm"] for c in cams.values()), default=None)
        link = out / f"draw-{d['draw']}" / "results" / "report.html"
        rows.append([
            str(d["draw"]), str(d["seed"]), status, _f(ml.get("max_point_mm")),
            _f((ms.get("paper") or {}).get("max_point_mm")), _f(z.get("rms"), ".2f"),
            _f(z.get("max_abs"), ".2f"),
            _f(v["nominal"]["position_rms_mm"]) if v else "-",
            _f(v["calibrated"]["position_rms_mm"]) if v else "-",
            _f(v["calibrated"]["orientation_rms_deg"], ".5f") if v else "-",
            "-" if ok is None else ("yes" if ok else "no"), _f(worst, ".3f"),
            _f((d.get("reconstruction") or {}).get("rms_mm")),
            Html(f"<a href='draw-{d['draw']}/results/report.html'>report</a>")
            if link.exists() else "-",
            (d.get("reason") or "") if d["status"] != "ok" else "",
        ])
        ok_cls = "" if ok is None else ("z0" if ok else "z3")
        classes.append(["", "", "" if d["status"] == "ok" else "z3", "", "",
                        z_class(z.get("rms")), z_class(z.get("max_abs")), "", ok_cls, ok_cls,
                        ok_cls, "", "", "", "wrap"])
    return rows, classes


def _z_groups(page: Page, study: dict) -> None:
    z = study["summary"].get("methods", {}).get("ml", {}).get("normalised_point_errors")
    if not z:
        return
    rows = [["group", "n", "RMS", "max |z|", "share within 2"]]
    classes = []
    for g, x in {"all": z, **z.get("by_group", {})}.items():
        rows.append([g, str(x["n"]), f"{x['rms']:.2f}", f"{x['max_abs']:.2f}",
                     f"{100 * x['share_within_2']:.0f} %"])
        classes.append(["", "", z_class(x["rms"]), z_class(x["max_abs"]), ""])
    page.raw(z_key("|error / SE| (the RMS of N(0, 1) is 1)"))
    page.table(rows, classes)


def _task_costs(study: dict) -> str:
    tc = study["task_costs"]
    if not tc.get("render_tasks"):
        return ""
    s = (
        f"render tasks: {tc['render_tasks']}, median {tc['render_task_s']['median']:.1f} s, "
        f"{tc['images_per_task']['median']:.0f} images; time outside the images "
        f"{100 * tc['share_outside_images']:.1f} %, starting the renderer "
        f"{100 * tc['share_starting_renderer']:.1f} %"
    )
    if "analysis_task_s" in tc:
        s += f"\nanalysis per draw: median {tc['analysis_task_s']['median']:.1f} s"
    return s


def _figure(page: Page, title: str, fig: dict | None, div_id: str, caption: str = "") -> None:
    if fig is not None:
        page.heading(title)
        page.plot(fig, f"fig-{div_id}", caption)


def study_page(out: Path, study: dict) -> Page:
    """The page of a study (its folder ``out``)."""
    c = study["config"]
    ok = [d for d in study["draws"] if d.get("status") == "ok"]
    spec = c.get("spec")
    page = Page(f"Study of {c['scene']}: {c['draws']} draws", str(Path(out).resolve()),
                study_command(study, out))
    page.cards(_cards(study))
    page.section("Summary")
    page.raw(f"<pre>{html.escape(format_headline(study))}</pre>")
    page.section("Yield", f"Share of the successful draws whose calibrated validation RMS is "
                 f"within the spec {spec} (Wilson 95 % interval).")
    _figure(page, "Yield with its 95 % interval", sf.yield_figure(study["summary"]), "yield")
    _figure(page, "Each draw against the spec", sf.spec_scatter(ok, spec), "spec-scatter",
            "Calibrated validation RMS of each draw; the dashed box is the spec.")
    page.section("Normalised errors", "ML (estimate - truth) / SE of the first-order point "
                 "parameters (A, S, l, r_p) over the draws: N(0, 1) if the SEs are right.")
    _figure(page, "Normalised ML errors against N(0, 1)", sf.z_histogram(ok), "z-histogram")
    _z_groups(page, study)
    if "contributions" in study:
        page.section("What to tighten", "From study.json 'contributions'.")
        rows, notes = contributions_rows(study["contributions"])
        for n in notes:
            page.note(n)
        page.table(rows)
    page.section("Distributions across draws")
    _figure(page, "Parameter errors of every draw against the ML standard errors",
            sf.parameter_errors(ok), "parameter-errors", "The paper's method: click its "
            "legend entry to show it (its errors are an order larger).")
    _figure(page, "Validation error before and after calibration, a line per build",
            sf.validation_lines(ok, spec), "validation")
    _figure(page, "Spread of the camera calibration over the draws", sf.camera_boxes(ok),
            "cameras")
    page.section("Draws", "Each draw's figures; cells coloured by |error / SE| and by the spec.")
    page.table(*draws_table(study, out), table_id="draws")
    if _task_costs(study):
        page.section("Task costs")
        page.raw(f"<pre>{html.escape(_task_costs(study))}</pre>")
    return page
