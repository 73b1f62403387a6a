"""The run report's HTML page (reports/page.py's template): headline numbers, the 3D view
of the lab (reports/lab3d.py, reports/lab_view.py), the sections of the report (Table 1
and the plan's prediction one row per component with coloured cells), the wand's image
coverage per camera and the PNG figures."""

from __future__ import annotations

from pathlib import Path

from prs_mocap.cameras.model import load_cameras
from prs_mocap.common.errors import MocapError
from prs_mocap.common.rundir import RunDir
from prs_mocap.reports.page import Page, z_class, z_key

LAB_NOTE = (
    "Drag to turn, scroll to zoom; the buttons switch between the whole lab and the "
    "manipulator close up, the menus pick the capture and the wand positions a camera "
    "sees; click a marker (or pick it below) for its rays into the cameras that saw it. "
    "Cameras: frusta to a quarter of their distance to the markers; dashed: the true ones. "
    "Bodies: the design model at the capture's commanded q (the as-built differs by the "
    "build tolerances, under a millimetre). The URL hash sets the state, e.g. "
    "#capture=phase1.1&marker=platform.1&view=close&eye=1.3,-1.3,0.8&wand=cam1."
)


def _headline(ev: dict) -> list[tuple[str, str, str]]:
    """The cards at the top: ML and paper errors, normalised errors, validation, cameras."""
    cards = []
    cal = ev.get("calibration", {})
    for m, name in (("ml", "ML"), ("paper", "paper's method")):
        e = cal.get(m, {}).get("errors")
        if e:
            cards.append((f"{name}: max point error vs truth", f"{e['max_point_mm']:.3f} mm", ""))
    z = cal.get("ml", {}).get("normalised_error")
    if z:
        cls = z_class(z["rms"])
        cards.append((f"ML error / SE: RMS over {z['n']}", f"{z['rms']:.2f}", cls))
        cards.append((f"ML max |error / SE| ({z['worst']})", f"{z['max_abs']:.2f}", ""))
    vt = cal.get("ml", {}).get("validation_truth") or {}
    if "calibrated" in vt and vt["calibrated"]["position_mm"]["n"]:
        p = vt["calibrated"]["position_mm"]["rms"]
        n = vt["nominal"]["position_mm"]["rms"]
        what = "validation vs true poses: nominal -> calibrated"
        cards.append((what, f"{n:.3f} -> {p:.3f} mm", ""))
    rec = ev.get("reconstruction", {})
    if rec.get("rms_mm") is not None:
        cards.append(("reconstruction RMS vs truth", f"{rec['rms_mm']:.4f} mm", ""))
    cams = ev.get("cameras", {})
    if "max_centre_mm" in cams:
        cards.append(("cameras: worst centre error", f"{cams['max_centre_mm']:.3f} mm", ""))
    return cards


def _lab_cameras(run: Path, ev: dict):
    from prs_mocap.reports.lab_view import LabCameras, camera_notes

    rd = RunDir(run)
    if rd.estimated_cameras.exists():
        cams, label = load_cameras(rd.estimated_cameras), "estimated"
        truth = load_cameras(rd.truth_cameras) if rd.truth_cameras.exists() else None
    elif rd.truth_cameras.exists():
        cams, label, truth = load_cameras(rd.truth_cameras), "truth", None
    else:
        return None
    return LabCameras(cams, label, truth, camera_notes(run, ev))


def _captures(run: Path) -> tuple[object | None, list[str]]:
    """(the run's design or None, its reconstructed captures in plan order)."""
    from prs_mocap.rig.design import load_run_design

    rd = RunDir(run)
    try:
        design = load_run_design(run)
        ids = [c.id for c in design.captures]
    except MocapError:  # no design: the reconstructions in file order
        design = None
        ids = sorted(f.stem for f in rd.reconstruction.glob("*.json"))
    return design, [c for c in ids if rd.reconstructed(c).exists()]


def lab_section(page: Page, run: Path, ev: dict) -> None:
    """The 3D view (element lab-3d) and the wand's image coverage, where the run has
    cameras and reconstructed captures."""
    from prs_mocap.reports.lab3d import capture_view, wand_coverage
    from prs_mocap.reports.lab_view import DIV_ID, lab_figure, wand_image_figure

    page.section("The lab in 3D", anchor="lab")
    lc = _lab_cameras(run, ev)
    design, ids = _captures(run)
    if lc is None or not ids or design is None:
        page.note("(not available: the view needs cameras, design.toml and reconstructions)")
        return
    views = [capture_view(run, design, c, lc.cams) for c in ids]
    marker = "platform.1" if "platform.1" in views[0].labels else views[0].labels[0]
    with_truth = RunDir(run).truth_markers_dir.is_dir()
    colour = "error vs truth (mm)" if with_truth else "SE (mm)"
    cov = wand_coverage(run, lc.cams)
    fig, script = lab_figure(views, 0, marker, lc, cov, colour, f"{DIV_ID}-marker")
    page.note(LAB_NOTE)
    page.raw(
        f"<p class='screen-only'><label>rays of marker <select id='{DIV_ID}-marker'>"
        "</select></label></p>"
    )
    page.plot(fig, DIV_ID, script=script, snapshot=True)
    if cov is not None:
        page.heading("The wand's coverage of each camera's image")
        page.note(
            "Ends of the calibration wave's wand (RUN/truth/markers/wand.*, evaluation only) "
            f"in the {lc.label} cameras' images (px), where a camera sees both ('seen'); "
            "'used': the frames the camera calibration used (RUN/cameras/report.json)."
        )
        page.plot(wand_image_figure(cov, lc.cams), "wand-coverage", modebar=False)


def run_page(run: Path, title: str, ev: dict, sections: list, figs: dict[str, Path]) -> Page:
    """The page of the report's sections (reports/run_report.py ``Section``) and figures."""
    truth = "with RUN/truth (evaluation)" if RunDir(run).truth.is_dir() else "no RUN/truth"
    page = Page(title, f"{Path(run).resolve()} ({truth})", f"prs-mocap report {run}")
    page.cards(_headline(ev))
    lab_section(page, run, ev)
    for s in sections:
        page.section(s.name, s.note, s.anchor)
        if s.key and s.classes:
            page.raw(z_key(s.key))
        page.table(s.html_rows or s.rows, s.classes or None, s.row_classes)
    page.section("Figures", "Written to RUN/results/figures/ as PNG files too.")
    for t, p in figs.items():
        page.image(t, p)
    return page

