"""`prs-mocap report RUN`: RUN/results/report.md and a self-contained report.html.

Sections: Table-1 comparison (paper, truth, paper's method, ML method, errors
and standard errors), camera calibration, reconstruction errors, validation
accuracy before and after calibration; figures in RUN/results/figures/
(embedded in the HTML as data URIs).  The report is evaluation: it reads
RUN/truth where present and says so where it is not.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prs_mocap.common.atomic import write_text_atomic
from prs_mocap.common.io import read_json
from prs_mocap.common.rundir import RunDir
from prs_mocap.cameras.model import load_cameras
from prs_mocap.reconstruction.exr import ExrError, read_render
from prs_mocap.rig.design import load_run_design
from prs_mocap.rig.kinematics import UnreachablePose

from prs_mocap.reports.paper_table import TABLE1
from prs_mocap.stages.reconstruct import sensor_and_blobs
from prs_mocap.reports.tables import markdown_grid, parameters_table, table1_comparison

METHODS = ("paper", "ml")


def _maybe(path: Path, what: str):
    return read_json(path, what) if path.exists() else None


def _camera_rows(run: Path, ev: dict) -> list[list[str]] | None:
    rep = _maybe(RunDir(run).camera_report, "camera report")
    errs = ev.get("cameras", {}).get("per_camera", {})
    if not rep and not errs:
        return None
    per = {c["camera"]: c for c in (rep or {}).get("cameras", [])}
    names = list(per) or list(errs)
    rows = [
        [
            "camera",
            "image error (px RMS)",
            "world error (mm)",
            "wand frames",
            "centre error (mm)",
            "rotation error (deg)",
            "focal error (%)",
            "model error (px RMS / max)",
        ]
    ]
    for n in names:
        r, e = per.get(n, {}), errs.get(n, {})

        def f(d, k, fmt):
            return fmt.format(d[k]) if k in d and d[k] is not None else "-"

        rows.append(
            [
                n,
                f(r, "image_rms_px", "{:.3f}"),
                f(r, "world_rms_mm", "{:.3f}"),
                f(r, "frames", "{}"),
                f(e, "centre_mm", "{:.3f}"),
                f(e, "rotation_deg", "{:.4f}"),
                f(e, "focal_pct", "{:.3f}"),
                "{rms:.4f} / {max:.4f}".format(**e["model_error_px"])
                if "model_error_px" in e
                else "-",
            ]
        )
    return rows


def _recon_rows(ev: dict) -> list[list[str]] | None:
    rec = ev.get("reconstruction")
    if not rec or not rec.get("captures"):
        return None
    rows = [
        [
            "capture",
            "labelled",
            "RMS error (mm)",
            "max error (mm)",
            "missing",
            "mislabelled",
            "scatter (mm, per frame)",
        ]
    ]
    for cid, r in rec["captures"].items():
        sc = (r.get("scatter_mm") or {}).get("std_mean_mm")
        rows.append(
            [
                cid,
                str(r["n_labelled"]),
                f"{r['rms_mm']:.4f}" if r["rms_mm"] is not None else "-",
                f"{r['max_mm']:.4f}" if r["max_mm"] is not None else "-",
                ", ".join(r["missing"]) or "0",
                ", ".join(r["mislabelled"]) or "0",
                " ".join(f"{x:.3f}" for x in sc) if sc else "-",
            ]
        )
    rows.append(
        [
            "all",
            "",
            f"{rec['rms_mm']:.4f}",
            f"{rec['max_mm']:.4f}",
            str(rec["misses"]),
            str(rec["mislabels"]),
            "",
        ]
    )
    return rows


def _validation_rows(ev: dict) -> list[list[str]] | None:
    rows = [
        [
            "method",
            "against",
            "model",
            "position RMS (mm)",
            "position max (mm)",
            "orientation RMS (deg)",
            "orientation max (deg)",
        ]
    ]
    for m, entry in ev.get("calibration", {}).items():
        for key, against in (
            ("validation", "measured poses (model's own frame)"),
            ("validation_truth", "TRUE poses (world frame)"),
        ):
            v = entry.get(key)
            for model in ("nominal", "calibrated"):
                if v and model in v:
                    p, o = v[model]["position_mm"], v[model]["orientation_deg"]
                    if p["n"]:
                        rows.append(
                            [
                                m,
                                against,
                                model,
                                f"{p['rms']:.4f}",
                                f"{p['max']:.4f}",
                                f"{o['rms']:.5f}",
                                f"{o['max']:.5f}",
                            ]
                        )
    return rows if len(rows) > 1 else None


def _c3d_rows(run: Path) -> list[list[str]] | None:
    """Where the markers of an imported run came from (RUN/reconstruction/source.json of
    import-c3d)."""
    src = _maybe(RunDir(run).import_source, "C3D import record")
    if not src:
        return None
    rows = [
        ["capture", "trial", "frames", "rate Hz", "units", "markers", "dropped", "not in the trial"]
    ]
    for cid, s in src["captures"].items():
        rows.append(
            [
                cid,
                Path(s["trial"]).name,
                str(s["frames"]),
                f"{s['rate_hz']:g}",
                s["units"],
                str(s["markers"]),
                ", ".join(f"{k} ({v})" for k, v in s["dropped"].items()) or "-",
                ", ".join(s["not_in_trial"]) or "-",
            ]
        )
    return rows


def make_figures(run: Path, ev: dict) -> dict[str, Path]:
    """Draw what the run has; returns {title: png path}."""
    from prs_mocap.reports import figures  # matplotlib only when a report is drawn

    out: dict[str, Path] = {}
    fig_dir = RunDir(run).figures
    design = load_run_design(run)
    cam_path = RunDir(run).estimated_cameras
    if not cam_path.exists():
        cam_path = RunDir(run).truth_cameras
    if not cam_path.exists():
        return out
    cams = load_cameras(cam_path)
    truth_cams = (
        load_cameras(RunDir(run).truth_cameras) if RunDir(run).truth_cameras.exists() else None
    )
    shown = next((c.id for c in design.captures if RunDir(run).reconstructed(c.id).exists()), None)
    markers = {}
    if shown:
        rec = read_json(RunDir(run).reconstructed(shown))
        markers = {k: np.asarray(v["xyz"]) for k, v in rec["markers"].items()}
    out["Camera layout"] = figures.camera_layout(
        cams, markers, fig_dir / "camera_layout.png", truth_cams
    )
    if shown:
        images = {}
        for c in cams:
            try:
                images[c.name] = read_render(run, shown, c.name)
            except ExrError:
                pass
        _, blob_cfg = sensor_and_blobs(design.scene)
        out[f"IR frames of {shown}"] = figures.ir_frames(
            images, cams, markers, blob_cfg, fig_dir / "ir_frames.png", f"capture {shown}"
        )
    rec = ev.get("reconstruction", {}).get("captures", {})
    if rec:
        rms_px = []
        for cid in rec:
            r = read_json(RunDir(run).reconstructed(cid))
            rms_px += [m["rms_px"] for m in r["markers"].values()]
        out["Reprojection residuals"] = figures.histogram(
            {"labelled markers": np.array(rms_px)},
            fig_dir / "residuals.png",
            "RMS reprojection error (px)",
            "Reconstruction residuals",
        )
    ml = RunDir(run).parameters("ml")
    truth = RunDir(run).truth_parameters
    if ml.exists() and truth.exists():
        p, t = read_json(ml), read_json(truth)
        se = p.get("standard_errors", {})
        rows = []
        for key in ("A", "S"):
            for i in range(3):
                for j, ax in enumerate("xyz"):
                    s = se.get(key, [[None] * 3] * 3)[i][j]
                    rows.append((f"{key}{i + 1}.{ax}", p[key][i][j] - t[key][i][j], s))
        for i in range(3):
            rows.append((f"l{i + 1}", p["l"][i] - t["l"][i], se.get("l", [None] * 3)[i]))
        rows.append(("r_p", p["r_p"] - t["r_p"], se.get("r_p")))
        out["ML parameter errors"] = figures.parameter_errors(
            rows, fig_dir / "parameter_errors.png", "ML estimate - truth"
        )
    return out


@dataclass
class Section:
    """One section of the report: its markdown table (rows, header first) and note, and
    where the HTML page shows another table (one row per component, coloured cells)."""

    name: str
    rows: list[list[str]] | None
    note: str
    html_rows: list[list[str]] | None = None
    classes: list[list[str]] | None = None
    row_classes: list[str] | None = None
    anchor: str | None = None
    key: str = ""  # the colour key of the coloured cells


def _table1_sections(run: Path, truth: dict | None, methods: dict[str, dict]) -> list[Section]:
    from prs_mocap.reports.components import parameters_rows, table1_rows

    if truth and methods:
        rows, classes, row_classes = table1_rows(TABLE1, truth, methods)
        note = (
            "Unit vectors, points in mm, angles in deg. Error columns: estimate - truth, "
            "with +- one standard error where the method reports it."
        )
        return [
            Section(
                "Table 1: paper, truth and calibration",
                table1_comparison(TABLE1, truth, methods),
                note,
                rows,
                classes,
                row_classes,
                "table-1",
                "|error| / ML SE",
            )
        ]
    if truth:
        return []
    out = [Section("Table 1", None, "RUN/truth is absent: no comparison with truth.")]
    if methods:
        from prs_mocap.rig.truth import truth_parameters

        nominal = truth_parameters(load_run_design(run).geometry)
        note = (
            "Unit vectors, points in mm, angles in deg, in the world frame of the markers; "
            "+- one standard error where the method reports it."
        )
        out.append(
            Section(
                "Calibrated parameters",
                parameters_table(nominal, methods),
                note,
                parameters_rows(nominal, methods),
                anchor="table-1",
            )
        )
    return out


def _c3d_section(run: Path) -> Section | None:
    c3d = _c3d_rows(run)
    if not c3d:
        return None
    cfg = read_json(RunDir(run).import_source).get("config", {})
    # an import from before common_shape existed used each marker's own shape
    shape = (
        "mean scatter shape of the trial"
        if cfg.get("common_shape", "own") == "trial"
        else "marker's own scatter shape"
    )
    note = (
        "Imported by prs-mocap import-c3d: each marker is the mean over the static frames that "
        "see it, its covariance S / n + "
        f"{cfg.get('common_ratio', 0):g} s P + ({cfg.get('cov_floor_mm', 0):g} mm)^2 I: S the "
        "marker's frame scatter over its n frames, P the "
        f"{shape}"
        " (determinant 1), s = tr(P^-1 S) / 3. World frame: "
        "the mocap system's (its L-frame / wand origin), not the manipulator base frame; every "
        "parameter above is in that frame."
    )
    return Section("Markers from C3D trials", c3d, note)


VALIDATION_NOTE = (
    "Platform pose predicted from commanded q by the nominal (design) and the calibrated model. "
    "Against measured poses: the rigid fit of the model's own platform markers (no truth needed; "
    "an error common to model and measurement cancels). Against TRUE poses: the frame of the "
    "spherical joints from RUN/truth, in the world (L-frame) frame (evaluation only)."
)


def _plan_section(run: Path, ev: dict) -> Section:
    from prs_mocap.reports.plan_section import prediction_table

    try:
        rows, classes, note = prediction_table(run, ev)
    except UnreachablePose as e:
        # the plan's prediction is a CRB at the design; a pose of its grid the design
        # cannot reach leaves this one section out, not the report
        rows, classes, note = None, [], f"No prediction: {e}."
    key = "achieved error / predicted SE"
    return Section("Predicted against achieved (ML)", rows, note, rows, classes, None, None, key)


def report_sections(run: Path, ev: dict) -> list[Section]:
    """Every section of the report, in its order."""
    from prs_mocap.reports.plan_section import skipped_note

    rd = RunDir(run)
    truth = _maybe(rd.truth_parameters, "truth parameters")
    methods = {m: read_json(rd.parameters(m)) for m in METHODS if rd.parameters(m).exists()}
    sections = _table1_sections(run, truth, methods)
    c3d = _c3d_section(run)
    if c3d:
        sections.append(c3d)
    cam_note = "From RUN/cameras/report.json and evaluation.json."
    sections.append(Section("Camera calibration", _camera_rows(run, ev), cam_note))
    rec_note = "Labelled markers against truth marker centres."
    sections.append(Section("Reconstruction", _recon_rows(ev), rec_note))
    sections.append(Section("Validation", _validation_rows(ev), VALIDATION_NOTE))
    sections.append(_plan_section(run, ev))
    if skipped_note(run):
        sections.append(Section("Paper's method: skipped", None, skipped_note(run)))
    return sections


def _write_md(path: Path, title: str, sections: list[Section], figs: dict[str, Path]) -> Path:
    md = [f"# {title}", ""]
    for s in sections:
        md += [f"## {s.name}", "", s.note, ""]
        md += [markdown_grid(s.rows), ""] if s.rows else ["(not available)", ""]
    md += ["## Figures", ""] + [f"![{t}](figures/{p.name})" for t, p in figs.items()]
    write_text_atomic(path, "\n".join(md) + "\n")
    return path


def build_report(run: Path, pdf: bool = False) -> tuple[Path, Path]:
    """Write report.md and report.html (and with ``pdf`` report.pdf, printed by headless
    Chromium) from evaluation.json and the run's files."""
    from prs_mocap.reports.run_page import run_page

    rd = RunDir(run)
    ev = _maybe(rd.evaluation, "evaluation") or {}
    sections = report_sections(run, ev)
    figs = make_figures(run, ev)
    title = f"PRS-Mocap report: {run.name}"
    md_path = _write_md(rd.report_md, title, sections, figs)
    html_path = run_page(run, title, ev, sections, figs).write(rd.report_html)
    if pdf:
        from prs_mocap.reports.page import print_pdf

        print_pdf(html_path, html_path.with_suffix(".pdf"))
    return md_path, html_path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help="report.md and report.html of RUN (of a study: STUDY/report.html from study.json)",
    )
    p.add_argument("run", type=Path)
    p.add_argument(
        "--pdf", action="store_true", help="also print the page to report.pdf (headless Chromium)"
    )

    def _run(a):
        if (a.run / "study.json").exists() and not RunDir(a.run).design_toml.exists():
            from prs_mocap.studies.results import rebuild_report

            h = rebuild_report(a.run, pdf=a.pdf)
            print(f"wrote {h}" + (f" and {h.with_suffix('.pdf')}" if a.pdf else ""))
            return 0
        md, h = build_report(a.run, pdf=a.pdf)
        print(f"wrote {md} and {h}" + (f" and {h.with_suffix('.pdf')}" if a.pdf else ""))
        return 0

    p.set_defaults(func=_run)
