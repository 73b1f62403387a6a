"""One HTML page template for the reports (run and study): head and CSS, a header with
the command that reproduces the page, headline cards, sections with tables, embedded PNG
images and plotly figures.  Everything goes into one file that works offline: images as
data URIs, plotly.js (the installed plotly package's bundle) once per page.

``print_pdf`` prints a written page to PDF with headless Chromium (A4 landscape).
"""

from __future__ import annotations

import base64
import html
import json
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from prs_mocap.common.atomic import atomic_path, write_text_atomic
from prs_mocap.common.errors import MocapError

CSS = """
:root{--ink:#1d2430;--muted:#5b6573;--line:#d9dee5;--head:#eef1f5;--accent:#2f6fb0;
--z0:#d6efd9;--z1:#fcefc0;--z2:#fbd5ae;--z3:#f5bcbc}
*{box-sizing:border-box}
body{font:14px/1.45 system-ui,"Segoe UI",Roboto,"DejaVu Sans",sans-serif;color:var(--ink);
margin:0;background:#f4f6f8}
main{max-width:1240px;margin:0 auto;padding:22px 30px 60px;background:#fff;min-height:100vh}
header h1{font-size:24px;margin:0 0 2px}
header .sub{color:var(--muted);margin:0 0 8px}
code,.cmd{font-family:ui-monospace,"DejaVu Sans Mono",monospace;font-size:12.5px}
.cmd{background:#f1f3f6;border:1px solid var(--line);border-radius:4px;padding:3px 8px;
display:inline-block}
nav.toc{margin:14px 0 4px;font-size:13px;columns:3 220px}
nav.toc a{color:var(--accent);text-decoration:none;display:block}
h2{font-size:18px;border-bottom:2px solid var(--line);padding-bottom:3px;margin:34px 0 8px}
h3{font-size:15px;margin:20px 0 6px}
p.note{color:var(--muted);max-width:100ch;margin:4px 0 8px}
.cards{display:flex;gap:10px;flex-wrap:wrap;margin:12px 0}
.card{border:1px solid var(--line);border-radius:6px;padding:7px 12px;min-width:150px}
.card .v{font-size:19px;font-weight:600;font-variant-numeric:tabular-nums}
.card .k{color:var(--muted);font-size:12px}
.tablewrap{overflow-x:auto;max-width:100%}
table{border-collapse:collapse;font-size:12px;margin:6px 0 4px}
th{background:var(--head);text-align:left;font-weight:600;padding:4px 8px;
border-bottom:1px solid #c3cad3;white-space:nowrap}
td{padding:2px 8px;border-bottom:1px solid #eceff3;white-space:nowrap}
td.num{text-align:right;font-family:ui-monospace,"DejaVu Sans Mono",monospace;
font-variant-numeric:tabular-nums}
tr.first td{border-top:1px solid #b9c1cc}
td.dim{color:#9aa3ad}
td.wrap{white-space:normal;min-width:320px;font-size:11.5px}
.z0{background:var(--z0)}.z1{background:var(--z1)}.z2{background:var(--z2)}
.z3{background:var(--z3)}
.print-only{display:none}
.key span{display:inline-block;padding:0 8px;margin-right:4px;border-radius:3px;
font-size:12px}
figure{margin:10px 0 16px}
figcaption{color:var(--muted);font-size:12.5px;max-width:100ch}
img{max-width:100%}
.plot{width:100%}
pre{background:#f6f7f9;border:1px solid var(--line);padding:8px;font-size:12px;
white-space:pre-wrap}
@page{size:A4 landscape;margin:10mm}
@media print{body{background:#fff}main{max-width:none;padding:0;min-height:0}
nav.toc,.screen-only,.no-print,.modebar{display:none!important}
.print-only{display:block;max-height:175mm}h2,h3{break-after:avoid}
figure,.card{break-inside:avoid}table{font-size:9.5px}
thead{display:table-header-group}tr{break-inside:avoid}
*{-webkit-print-color-adjust:exact;print-color-adjust:exact}}
"""

# Printing: each figure of class "snap" (a WebGL view prints blank) is replaced by a PNG
# of its state, once drawn: on "beforeprint", or at load when the URL hash holds "print"
# (print_pdf opens the page so, and Chromium's virtual time lets the PNG arrive first).
SNAPSHOT_JS = """(function(){
function snap(gd){if(gd.getAttribute('data-snap'))return Promise.resolve();
 gd.setAttribute('data-snap','1');
 return Plotly.toImage(gd,{format:'png',width:1000,height:600}).then(function(url){
  var img=document.createElement('img');img.className='print-only';img.src=url;
  img.alt=gd.id;gd.parentNode.insertBefore(img,gd.nextSibling);gd.classList.add('no-print');});}
function all(){return Promise.all(Array.prototype.map.call(document.querySelectorAll('.snap'),
 function(gd){return new Promise(function(ok){(function wait(){
  if(gd.getAttribute('data-drawn'))ok(snap(gd));else setTimeout(wait,50);})();});}));}
window.addEventListener('beforeprint',all);
if(/(^|[#&])print(&|$)/.test(location.hash))all();})();"""

# |error| / SE bands of the coloured cells: within 1, 2, 3 standard errors, beyond
Z_BANDS = (1.0, 2.0, 3.0)


def z_class(z: float | None) -> str:
    """CSS class of a cell by |error| / SE: z0 < 1 <= z1 < 2 <= z2 < 3 <= z3; '' for None."""
    if z is None or z != z:
        return ""
    a = abs(z)
    return f"z{sum(a >= b for b in Z_BANDS)}"


def z_key(what: str = "|error| / SE") -> str:
    """The colour key of z_class cells, as HTML."""
    return (
        f"<p class='key'>{html.escape(what)}: <span class='z0'>&lt; 1</span>"
        "<span class='z1'>1 - 2</span><span class='z2'>2 - 3</span>"
        "<span class='z3'>&ge; 3</span></p>"
    )


def _plotly_js() -> str:
    """The installed plotly package's plotly.js bundle, safe inside a <script> element.
    Its one 1-px PNG literal is written with an escaped comma, so that counting a page's
    'data:image/png;base64,' finds the page's own images only."""
    from plotly.offline import get_plotlyjs

    return get_plotlyjs().replace('"data:image/png;base64,', '"data:image/png;base64\\x2c')


def _json_for_script(obj) -> str:
    """JSON that cannot end a <script> element early ('</' written as '<\\/')."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")


class Html(str):
    """A table cell (or fragment) that is HTML already: written as it is, not escaped."""


def _slug(title: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", title.lower()).strip("-") or "section"


@dataclass
class Page:
    """An HTML report page built part by part; ``render`` gives the whole document."""

    title: str
    subtitle: str = ""
    command: str = ""
    parts: list[str] = field(default_factory=list)
    toc: list[tuple[str, str]] = field(default_factory=list)
    n_plots: int = 0

    def raw(self, fragment: str) -> None:
        self.parts.append(fragment)

    def section(self, title: str, note: str = "", anchor: str | None = None) -> str:
        """An <h2> (listed in the contents) with an optional note; returns its anchor."""
        anchor = anchor or _slug(title)
        self.toc.append((anchor, title))
        self.parts.append(f"<h2 id='{anchor}'>{html.escape(title)}</h2>")
        if note:
            self.note(note)
        return anchor

    def heading(self, title: str) -> None:
        self.parts.append(f"<h3>{html.escape(title)}</h3>")

    def note(self, text: str) -> None:
        self.parts.append(f"<p class='note'>{html.escape(text)}</p>")

    def cards(self, items: list[tuple[str, str, str]]) -> None:
        """Headline numbers: (label, value, CSS class) each."""
        cells = "".join(
            f"<div class='card {c}'><div class='v'>{html.escape(v)}</div>"
            f"<div class='k'>{html.escape(k)}</div></div>"
            for k, v, c in items
        )
        self.parts.append(f"<div class='cards'>{cells}</div>")

    def table(
        self,
        rows: list[list[str]] | None,
        classes: list[list[str]] | None = None,
        row_classes: list[str] | None = None,
        table_id: str | None = None,
    ) -> None:
        """rows[0] is the header; classes[r][c] (for rows[1:]) adds CSS classes to a cell;
        a cell that reads as a number is right-aligned in monospace."""
        if not rows:
            self.parts.append("<p>(not available)</p>")
            return
        ident = f" id='{table_id}'" if table_id else ""
        h = [f"<div class='tablewrap'><table{ident}><thead><tr>"]
        h += [f"<th>{html.escape(c)}</th>" for c in rows[0]]
        h.append("</tr></thead><tbody>")
        for r, row in enumerate(rows[1:]):
            rc = row_classes[r] if row_classes else ""
            h.append(f"<tr class='{rc}'>" if rc else "<tr>")
            for c, cell in enumerate(row):
                cls = classes[r][c] if classes else ""
                if _NUMERIC.match(cell):
                    cls = f"num {cls}".strip()
                h.append(f"<td class='{cls}'>" if cls else "<td>")
                h.append(f"{cell if isinstance(cell, Html) else html.escape(cell)}</td>")
            h.append("</tr>")
        h.append("</tbody></table></div>")
        self.parts.append("".join(h))

    def image(self, title: str, png: Path, caption: str = "") -> None:
        """A PNG embedded as a data URI, with its title above."""
        data = base64.b64encode(Path(png).read_bytes()).decode()
        cap = f"<figcaption>{html.escape(caption)}</figcaption>" if caption else ""
        self.parts.append(
            f"<figure><h3>{html.escape(title)}</h3><img alt='{html.escape(title)}' "
            f"src='data:image/png;base64,{data}'>{cap}</figure>"
        )

    def plot(
        self,
        fig: dict,
        div_id: str,
        caption: str = "",
        script: str = "",
        modebar: bool = True,
        snapshot: bool = False,
    ) -> None:
        """A plotly figure {data, layout} drawn into <div id=div_id>; ``script`` (the body of
        a JavaScript function of ``gd``, the figure's element; a promise it returns is
        waited for) runs once it is drawn, then the element gets data-drawn="1".
        ``snapshot``: printed as a PNG of its state (a WebGL view does not print)."""
        self.n_plots += 1
        cap = f"<figcaption>{html.escape(caption)}</figcaption>" if caption else ""
        config = {"displaylogo": False, "responsive": True}
        if not modebar:
            config["displayModeBar"] = False
        cls = "plot snap" if snapshot else "plot"
        self.parts.append(
            f"<figure><div id='{div_id}' class='{cls}'></div>{cap}</figure>"
            f"<script>(function(){{var fig={_json_for_script(fig)};"
            f"Plotly.newPlot('{div_id}',fig.data,fig.layout,{_json_for_script(config)})"
            f".then(function(gd){{return (function(gd){{{script}}})(gd);}})"
            f".then(function(){{document.getElementById('{div_id}')"
            ".setAttribute('data-drawn','1');});})();</script>"
        )

    def render(self) -> str:
        head = [
            "<!doctype html><html lang='en'><head><meta charset='utf-8'>",
            "<meta name='viewport' content='width=device-width,initial-scale=1'>",
            f"<title>{html.escape(self.title)}</title><style>{CSS}</style>",
        ]
        if self.n_plots:
            head.append(f"<script>{_plotly_js()}</script>")
        head.append("</head><body><main><header>")
        head.append(f"<h1>{html.escape(self.title)}</h1>")
        if self.subtitle:
            head.append(f"<p class='sub'>{html.escape(self.subtitle)}</p>")
        if self.command:
            head.append(f"<p>Made by <span class='cmd'>{html.escape(self.command)}</span></p>")
        if self.toc:
            links = "".join(f"<a href='#{a}'>{html.escape(t)}</a>" for a, t in self.toc)
            head.append(f"<nav class='toc'>{links}</nav>")
        head.append("</header>")
        tail = [f"<script>{SNAPSHOT_JS}</script>"] if self.n_plots else []
        return "\n".join(head + self.parts + tail + ["</main></body></html>"])

    def write(self, path: Path) -> Path:
        write_text_atomic(path, self.render())
        return path


_NUMERIC = re.compile(r"^[-+]?(\d[\d,]*\.?\d*|\.\d+)([eE][-+]?\d+)?( ?%)?$|^-$")


class ChromiumMissing(MocapError):
    """No Chromium to print a report to PDF with."""


class PrintFailed(MocapError):
    """Chromium ran but wrote no PDF."""


CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",  # WebGL (the 3D view) in software, without a warning
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)


def chromium() -> str:
    """The Chromium executable (``chromium`` or ``chromium-browser`` on PATH)."""
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if not exe:
        raise ChromiumMissing(
            "chromium: not found on PATH; a PDF print needs it (apt-get install chromium)"
        )
    return exe


def print_pdf(page: Path, pdf: Path, timeout_s: float = 300.0) -> Path:
    """Print the HTML file ``page`` to ``pdf`` (A4 landscape, as the page's CSS asks) with
    headless Chromium; the scripts (the plotly figures) run before the print."""
    exe = chromium()
    with tempfile.TemporaryDirectory(prefix="prs-mocap-chromium-") as profile:
        with atomic_path(Path(pdf), suffix=".pdf") as tmp:
            p = subprocess.run(
                [
                    exe,
                    *CHROMIUM_FLAGS,
                    f"--user-data-dir={profile}",
                    "--virtual-time-budget=20000",
                    # the figures are drawn at the window's width: that of the A4 page
                    "--window-size=1040,1400",
                    "--no-pdf-header-footer",
                    f"--print-to-pdf={tmp}",
                    Path(page).resolve().as_uri() + "#print",
                ],
                capture_output=True,
                text=True,
                timeout=timeout_s,
            )
            if p.returncode != 0 or not Path(tmp).exists() or Path(tmp).stat().st_size == 0:
                tail = (p.stderr or "").strip().splitlines()[-1:] or ["no output"]
                raise PrintFailed(f"{page}: chromium wrote no PDF ({tail[0]})")
    return Path(pdf)
