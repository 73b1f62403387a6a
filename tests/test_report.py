"""The report of a small real run: tables filled, figures drawn, HTML opens in headless Chromium."""
from __future__ import annotations

import shutil
import subprocess

import pytest

from tests.helpers import clone_run, prs_mocap

pytestmark = pytest.mark.render          # every test here renders (or runs Blender)


@pytest.fixture(scope="module")
def reported_run(rendered_run, tmp_path_factory):
    run = clone_run(rendered_run, tmp_path_factory.mktemp("report") / "run")
    prs_mocap("render", "scenes/vandriel2009.toml", "--out", str(run), "--truth-only")   # all captures' truth
    prs_mocap("reconstruct", str(run), "--cameras", "truth")
    # the calibration needs every Phase I/II capture: use exact markers (the paper's CAD test)
    prs_mocap("calibrate", str(run), "--method", "paper", "--markers", "truth")
    prs_mocap("calibrate", str(run), "--method", "ml", "--markers", "truth")
    prs_mocap("evaluate", str(run))
    prs_mocap("report", str(run))
    return run


def test_report_files(reported_run):
    md = (reported_run / "results" / "report.md").read_text()
    assert "| A2 | [-689.0900 0.0000 0.0000] |" in md          # the Table-1 row, paper column
    assert "## Reconstruction" in md and "phase1.5" in md
    for fig in ("camera_layout", "ir_frames", "residuals", "parameter_errors"):
        assert (reported_run / "results" / "figures" / f"{fig}.png").stat().st_size > 5000
    html = (reported_run / "results" / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 4 and "src='figures/" not in html   # self-contained


def test_report_opens_in_headless_chromium(reported_run, tmp_path):
    chromium = shutil.which("chromium")
    assert chromium, "Debian's chromium is missing: `make test` installs it"
    shot = tmp_path / "report.png"
    p = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                        "--disable-background-networking", "--disable-component-update", "--disable-sync",
                        f"--user-data-dir={tmp_path / 'profile'}", "--enable-logging=stderr", "--v=0",
                        "--window-size=1200,1600", f"--screenshot={shot}",
                        (reported_run / "results" / "report.html").as_uri()],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "Uncaught" not in p.stderr and "Failed to load resource" not in p.stderr
    import matplotlib.image as mpimg
    img = mpimg.imread(shot)[..., :3]
    # not blank: a page of tables and figures has dark text on white and grey figure pixels
    assert img.std() > 0.05 and (img.mean(axis=2) < 0.5).mean() > 0.005
