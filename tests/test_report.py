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


# Observers added to a copy of the page: the first records uncaught errors and
# console.error calls from the start; the second waits until the 3D view has drawn the
# state its URL hash asks for (the view then sets data-capture) and writes what the
# plotly figure holds (gd.data) into <pre id="probe"> for --dump-dom to print.
ERROR_HOOK = """<script>window.__errors=[];
window.addEventListener('error',function(e){__errors.push('error: '+e.message);});
window.addEventListener('unhandledrejection',function(e){__errors.push('rejection: '+e.reason);});
var __ce=console.error;console.error=function(){
__errors.push('console.error: '+Array.prototype.join.call(arguments,' '));__ce.apply(console,arguments);};
</script>"""
PROBE = """<script>(function wait(){var gd=document.getElementById('lab-3d');
if(!gd||!gd.data||!gd.getAttribute('data-capture')){return setTimeout(wait,100);}
var out={capture:gd.getAttribute('data-capture'),marker:gd.getAttribute('data-marker'),
errors:window.__errors,traces:gd.data.map(function(t){return {meta:t.meta||null,name:t.name,
points:(t.x||[]).filter(function(v){return v!==null;}).length,text:t.text||null,
labels:t.customdata||null};})};
var pre=document.createElement('pre');pre.id='probe';pre.textContent=JSON.stringify(out);
document.body.appendChild(pre);})();</script>"""


def test_report_3d_view_in_headless_chromium(reported_run, tmp_path):
    """The run report's 3D view drawn by headless Chromium for a capture and marker the URL
    hash picks: no error on the console, every camera of the run, every labelled marker of
    that capture, and one ray per camera that saw the chosen marker."""
    import html as html_lib
    import json
    import re
    from prs_mocap.cameras.model import load_cameras
    from prs_mocap.rig.design import load_run_design
    chromium = shutil.which("chromium")
    assert chromium, "Debian's chromium is missing: `make test` installs it"
    page = (reported_run / "results" / "report.html").read_text()
    assert page.count("id='lab-3d'") == 1 and "<script src=" not in page    # plotly.js is inline
    copy = tmp_path / "report.html"
    copy.write_text(page.replace("<head>", "<head>" + ERROR_HOOK, 1).replace("</body>", PROBE + "</body>", 1))
    design = load_run_design(reported_run)
    shown = [c.id for c in design.captures if (reported_run / "reconstruction" / f"{c.id}.json").exists()]
    assert len(shown) >= 2
    capture = shown[-1]                                   # not the view's first: the hash switches it
    rec = json.loads((reported_run / "reconstruction" / f"{capture}.json").read_text())["markers"]
    marker = sorted(rec)[-1]
    p = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
                        "--disable-quic", "--no-first-run", "--disable-background-networking",
                        "--disable-component-update", "--disable-sync", f"--user-data-dir={tmp_path / 'profile'}",
                        "--enable-logging=stderr", "--v=0", "--window-size=1300,1000",
                        "--virtual-time-budget=60000", "--dump-dom",
                        f"{copy.as_uri()}#capture={capture}&marker={marker}&eye=-1.4,0.8,0.9"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "Uncaught" not in p.stderr and "Failed to load resource" not in p.stderr
    found = re.search(r'<pre id="probe">(.*?)</pre>', p.stdout, re.S)
    assert found, "the 3D view never drew its capture: " + p.stderr[-2000:]
    probe = json.loads(html_lib.unescape(found.group(1)))
    assert probe["errors"] == [], probe["errors"]
    assert probe["capture"] == capture and probe["marker"] == marker
    traces = {t["meta"]: t for t in probe["traces"] if t["meta"]}
    # no estimated cameras in this run (reconstructed with the truth's): the view shows those
    cams = load_cameras(reported_run / "truth" / "cameras.json")
    assert traces["cameras"]["text"] == [c.name for c in cams] and len(cams) == 8
    assert traces["cameras"]["points"] == len(cams)
    assert sorted(traces["markers"]["labels"]) == sorted(rec) and traces["markers"]["points"] == len(rec)
    # a ray is two points (camera centre, marker): one per camera the reconstruction names
    assert traces["rays"]["points"] == 2 * len(rec[marker]["views"]) and len(rec[marker]["views"]) >= 2
    assert traces["bodies"]["points"] > 3 * 6                   # rails, axes, legs and the platform


def _html_table(page: str, table_id: str) -> list[list[str]]:
    """The cells' text of the table after the element id=table_id of a report page."""
    import html as html_lib
    import re
    start = page.index(f"id='{table_id}'")
    body = page[start:page.index("</table>", start)]
    rows = []
    for tr in re.findall(r"<tr[^>]*>(.*?)</tr>", body, re.S):
        cells = re.findall(r"<t[dh][^>]*>(.*?)</t[dh]>", tr, re.S)
        rows.append([html_lib.unescape(re.sub(r"<[^>]+>", "", c)) for c in cells])
    return rows


def test_report_table1_one_row_per_component(reported_run):
    """The HTML Table 1: a row per scalar, and its ML error / SE where the evaluation
    normalises one (reports/evaluation.py, computed there independently), the same number;
    '-' where it does not (an axis' component along itself, A's y)."""
    import json
    page = (reported_run / "results" / "report.html").read_text()
    rows = _html_table(page, "table-1")
    head, body = rows[0], {r[0]: r for r in rows[1:]}
    assert len(body) == 4 * 9 + 3 + 3                    # s_p, s_r, A, S per component; l; r_p, alpha, beta
    z_col = head.index("(ML - truth) / SE")
    ev = json.loads((reported_run / "results" / "evaluation.json").read_text())
    per = ev["calibration"]["ml"]["normalised_error"]["per_parameter"]
    for name, z in per.items():                           # "S[1].x" -> "S2 x", "l[0]" -> "l1"
        key, _, rest = name.partition("[")
        i, _, ax = rest.partition("]")
        row = key if not rest else f"{key}{int(i) + 1}" + (f" {ax.lstrip('.')}" if ax else "")
        # the evaluation rounds to 3 digits, the table to 2
        assert abs(float(body[row][z_col]) - z) <= 0.0051, (row, body[row][z_col], z)
    assert body["A1 y"][z_col] == "-" and body["s_p1 x"][z_col] == "-"
    assert len(per) == sum(r[z_col] != "-" for r in body.values()) - 2    # alpha, beta are not normalised there


def test_study_page_what_to_tighten_only_when_present(tmp_path):
    """The study page of a stored study: the table of draws holds every draw, and the
    what-to-tighten section appears only when study.json has 'contributions'."""
    import json
    from pathlib import Path
    from prs_mocap.reports.study_page import study_page
    study = json.loads(Path("docs/studies/as_built20/study.json").read_text())
    page = study_page(tmp_path, study).render()
    assert "What to tighten" not in page and page.count("data:image/png;base64,") == 0
    draws = _html_table(page, "draws")
    assert [r[0] for r in draws[1:]] == [str(d["draw"]) for d in study["draws"]]
    failed = [r for r in draws[1:] if r[2].startswith("failed")]
    assert len(failed) == study["counts"]["failed"] and all(r[-1] for r in failed)   # with the reason
    study["contributions"] = {"rail_position_mm": {"share": 0.61, "limit": 0.5},
                              "leg_length_mm": {"share": 0.22, "limit": 0.2}, "note": "shares of the variance"}
    page = study_page(tmp_path, study).render()
    assert "What to tighten" in page and "note: shares of the variance" in page
    assert ">rail_position_mm<" in page and ">0.61<" in page
