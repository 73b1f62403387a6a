"""The plotly figures of the run report's lab view (reports/lab3d.py gathers what they
show): the 3D view (element ``lab-3d``) with its capture and wand menus, the rays of
the chosen marker and the URL-hash state, and the wand's coverage of each camera's image.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prs_mocap.cameras.model import Camera
from prs_mocap.reports.lab3d import (
    ERROR_SCALE,
    FRUSTUM_SHARE,
    CaptureView,
    WandCoverage,
    _polylines,
    _pts,
    frustum,
)

DIV_ID = "lab-3d"
EYE = {"x": 1.0, "y": -1.1, "z": 0.65}
EST, TRUE, RAY, BODY = "#2f6fb0", "#7f8c99", "#e8730c", "#3a4454"

# runs once the view is drawn (page.py: gd is the element, L the view's data)
LAB_JS = r"""
var st={ci:L.start,label:L.marker,wand:'hidden'};
function ix(m){for(var i=0;i<gd.data.length;i++){if(gd.data[i].meta===m)return i;}return -1;}
function rays(c,k){var x=[],y=[],z=[];c.views[k].forEach(function(v){var C=L.centres[v];
 x.push(C[0],c.x[k],null);y.push(C[1],c.y[k],null);z.push(C[2],c.z[k],null);});
 return {x:x,y:y,z:z};}
function fill(c){var s=document.getElementById(L.select);if(!s)return;s.innerHTML='';
 c.labels.forEach(function(l){var o=document.createElement('option');o.value=l;
 o.textContent=l;s.appendChild(o);});s.value=st.label;}
function show(ci,label){var c=L.captures[ci];var k=c.labels.indexOf(label);
 if(k<0)k=c.labels.indexOf(st.label);if(k<0)k=0;st.ci=ci;st.label=c.labels[k];
 var r=rays(c,k),ib=ix('bodies'),im=ix('markers'),ir=ix('rays');
 var n=c.views[k].length;
 return Plotly.update(gd,{x:[c.bodies.x,c.x,r.x],y:[c.bodies.y,c.y,r.y],z:[c.bodies.z,c.z,r.z]},
  {'title.text':c.id+': '+c.labels.length+' labelled markers; rays of '+st.label+
   ' into its '+n+' cameras','updatemenus[1].active':ci},[ib,im,ir])
 .then(function(){return Plotly.restyle(gd,{'marker.color':[c.c],hovertext:[c.text],
  customdata:[c.labels]},[im]);})
 .then(function(){return Plotly.restyle(gd,{name:['rays of '+st.label+' ('+n+')']},[ir]);})
 .then(function(){fill(c);gd.setAttribute('data-capture',c.id);
  gd.setAttribute('data-marker',st.label);});}
function wand(w){var i=ix('wand');if(i<0||!L.wand)return Promise.resolve();st.wand=w;
 if(w==='hidden')return Plotly.restyle(gd,{visible:['legendonly']},[i]).then(function(){
  return Plotly.relayout(gd,{'updatemenus[2].active':0});});
 var f=w==='all'?L.wand.all:L.wand.seen[w],x=[],y=[],z=[],t=[];
 f.forEach(function(j){x.push(L.wand.x[j]);y.push(L.wand.y[j]);z.push(L.wand.z[j]);
  t.push(L.wand.text[j]);});
 var nm=w==='all'?'wand positions ('+f.length+')':
  'wand positions '+L.names[w]+' sees ('+f.length+')';
 return Plotly.restyle(gd,{visible:[true],x:[x],y:[y],z:[z],hovertext:[t],name:[nm]},[i])
 .then(function(){return Plotly.relayout(gd,{'updatemenus[2].active':w==='all'?1:w+2});});}
function hashState(){var h={};location.hash.replace(/^#/,'').split('&').forEach(function(p){
 var kv=p.split('=');if(kv.length===2)h[decodeURIComponent(kv[0])]=decodeURIComponent(kv[1]);});
 return h;}
function idle(){var c=L.captures[st.ci];fill(c);gd.setAttribute('data-capture',c.id);
 gd.setAttribute('data-marker',st.label);return Promise.resolve();}
function apply(){var h=hashState(),ci=st.ci;
 if(!(h.capture||h.marker||h.view||h.eye||h.wand))return idle();
 if(h.capture){var j=L.captures.map(function(c){return c.id;}).indexOf(h.capture);
  if(j>=0)ci=j;}
 var p=show(ci,h.marker||st.label);
 if(h.wand){var w=h.wand==='all'||h.wand==='hidden'?h.wand:L.names.indexOf(h.wand);
  if(w!==-1)p=p.then(function(){return wand(w);});}
 if(h.view&&L.views[h.view]){p=p.then(function(){
  return Plotly.relayout(gd,Object.assign({'updatemenus[0].active':h.view==='close'?1:0},
  L.views[h.view]));});}
 if(h.eye){var e=h.eye.split(',').map(Number);if(e.length===3&&e.every(isFinite))
  p=p.then(function(){return Plotly.relayout(gd,{'scene.camera.eye':{x:e[0],y:e[1],z:e[2]}});});}
 if(h.at){p=p.then(function(){var a=document.getElementById(h.at);if(a)a.scrollIntoView();});}
 return p;}
gd.on('plotly_buttonclicked',function(e){var a=e.button.args||[];
 if(a[0]==='capture')show(a[1],st.label);else if(a[0]==='wand')wand(a[1]);});
gd.on('plotly_click',function(e){var p=e.points&&e.points[0];
 if(p&&p.data.meta==='markers')show(st.ci,p.data.customdata[p.pointNumber]);});
var sel=document.getElementById(L.select);
if(sel)sel.addEventListener('change',function(){show(st.ci,sel.value);});
window.addEventListener('hashchange',apply);
return apply();
"""


@dataclass
class LabCameras:
    """The cameras of the view: the ones the run measured with (estimated, or truth when it
    has no estimate: ``label``), the true ones (or None), and hover notes per camera."""

    cams: list[Camera]
    label: str
    truth: list[Camera] | None
    notes: dict[str, str]


def _camera_traces(lc: LabCameras, depth: np.ndarray) -> list[dict]:
    out = []
    sets = [(lc.cams, lc.label, EST, "solid", "cameras")]
    if lc.truth:
        sets.append((lc.truth, "truth", TRUE, "dash", "cameras_truth"))
    for cams, label, colour, dash, meta in sets:
        d = {c.name: depth[k] for k, c in enumerate(lc.cams)}
        lines = _polylines([frustum(c, d.get(c.name, float(np.median(depth)))) for c in cams])
        group = f"cameras ({label})"
        out.append(
            {
                "type": "scatter3d", "mode": "lines", "name": group, "legendgroup": group,
                "line": {"color": colour, "width": 2, "dash": dash}, "hoverinfo": "skip",
                **_pts(lines),
            }
        )
        C = np.array([c.center for c in cams])
        tips = [f"<b>{c.name}</b> ({label})<br>{lc.notes.get(c.name, '')}" for c in cams]
        out.append(
            {
                "type": "scatter3d", "mode": "markers+text" if meta == "cameras" else "markers",
                "name": f"{label} centres", "legendgroup": group, "showlegend": False,
                "meta": meta, "text": [c.name for c in cams], "textposition": "top center",
                "textfont": {"size": 11, "color": colour}, "hovertext": tips, "hoverinfo": "text",
                "marker": {"size": 4 if meta == "cameras" else 5, "color": colour,
                           "symbol": "circle" if meta == "cameras" else "x"},
                **_pts(C),
            }
        )
    return out


def _world_axes(length: float) -> list[dict]:
    out = []
    for k, (ax, colour) in enumerate(zip("xyz", ("#d62728", "#2ca02c", "#1f77b4"))):
        end = np.zeros(3)
        end[k] = length
        out.append(
            {
                "type": "scatter3d", "mode": "lines", "name": "world frame (x, y, z)",
                "legendgroup": "world", "showlegend": k == 0, "hoverinfo": "skip",
                "line": {"color": colour, "width": 5}, **_pts(np.stack([np.zeros(3), end])),
            }
        )
    return out


def _title(cv: CaptureView, k: int) -> str:
    """The view's title: the LAB_JS ``show`` one."""
    return (f"{cv.id}: {len(cv.labels)} labelled markers; rays of {cv.labels[k]} into its "
            f"{len(cv.views[k])} cameras")


def _rays(cv: CaptureView, k: int, cams: list[Camera]) -> np.ndarray:
    """Polylines from each camera that saw marker k to it."""
    return _polylines([np.stack([cams[v].center, cv.xyz[k]]) for v in cv.views[k]])


def _capture_traces(
    cv: CaptureView, k: int, cams: list[Camera], colour_title: str, cmax: float
) -> list[dict]:
    """Bodies, markers and the rays of marker k of one capture (the view at load)."""
    return [
        {
            "type": "scatter3d", "mode": "lines", "name": "manipulator (design model at q)",
            "meta": "bodies", "line": {"color": BODY, "width": 5}, "hoverinfo": "skip",
            **_pts(cv.bodies),
        },
        {
            "type": "scatter3d", "mode": "markers", "name": "labelled markers",
            "meta": "markers", "customdata": cv.labels, "hovertext": cv.text,
            "hoverinfo": "text",
            "marker": {
                "size": 5, "color": [round(float(v), 5) for v in cv.value],
                "colorscale": ERROR_SCALE, "cmin": 0.0, "cmax": cmax,
                "line": {"width": 0.5, "color": "#333"},
                "colorbar": {"title": {"text": colour_title}, "len": 0.5, "thickness": 14,
                             "x": 1.0, "y": 0.3},
            },
            **_pts(cv.xyz),
        },
        {
            "type": "scatter3d", "mode": "lines", "meta": "rays",
            "name": f"rays of {cv.labels[k]} ({len(cv.views[k])})",
            "line": {"color": RAY, "width": 3}, "hoverinfo": "skip", **_pts(_rays(cv, k, cams)),
        },
    ]


def _wand_trace(cov: WandCoverage) -> dict:
    n = cov.seen.sum(axis=0)
    return {
        "type": "scatter3d", "mode": "markers", "name": "wand positions", "meta": "wand",
        "visible": "legendonly", "hoverinfo": "text",
        "hovertext": [f"wand.{k + 1}: both ends in {int(v)} cameras" for k, v in enumerate(n)],
        "marker": {"size": 2, "color": "#8c564b", "opacity": 0.6}, **_pts(cov.mid),
    }


def view_ranges(views: list[CaptureView], margin_mm: float = 80.0) -> dict:
    """relayout arguments of the two views: the whole lab, the manipulator close up (the
    box of every capture's markers and bodies, ``margin_mm`` around; the rest clipped)."""
    P = np.vstack([np.vstack([cv.xyz, cv.bodies]) for cv in views])
    P = P[np.all(np.isfinite(P), axis=1)]
    lo, hi = P.min(axis=0) - margin_mm, P.max(axis=0) + margin_mm
    close = {f"scene.{a}axis.range": [round(float(lo[k]), 1), round(float(hi[k]), 1)]
             for k, a in enumerate("xyz")}
    lab = {f"scene.{a}axis.autorange": True for a in "xyz"}
    return {"lab": lab, "close": close}


def _menus(views: list[CaptureView], start: int, lc: LabCameras, cov: WandCoverage | None):
    ranges = view_ranges(views)
    menus = [
        {
            "type": "buttons", "direction": "right", "x": 0.01, "xanchor": "left", "y": 0.99,
            "yanchor": "top", "bgcolor": "#fff", "font": {"size": 11}, "active": 0,
            "buttons": [
                {"label": "whole lab", "method": "relayout", "args": [ranges["lab"]]},
                {"label": "manipulator close up", "method": "relayout",
                 "args": [ranges["close"]]},
            ],
        },
        {
            "type": "dropdown", "active": start, "x": 0.99, "xanchor": "right", "y": 0.99,
            "yanchor": "top", "bgcolor": "#fff", "font": {"size": 11},
            "buttons": [
                {"label": f"capture {v.id}", "method": "skip", "args": ["capture", k]}
                for k, v in enumerate(views)
            ],
        }
    ]
    if cov is not None:
        buttons = [{"label": "wand: hidden", "method": "skip", "args": ["wand", "hidden"]}]
        buttons.append({"label": "wand: all positions", "method": "skip", "args": ["wand", "all"]})
        for k, c in enumerate(lc.cams):
            used = cov.frames_used.get(c.name)
            tail = f" ({used} in the bundle)" if used is not None else ""
            buttons.append({"label": f"wand: {c.name} sees{tail}", "method": "skip",
                            "args": ["wand", k]})
        menus.append(
            {
                "type": "dropdown", "active": 0, "x": 0.99, "xanchor": "right", "y": 0.92,
                "yanchor": "top", "bgcolor": "#fff", "font": {"size": 11}, "buttons": buttons,
            }
        )
    return menus


def _scale_max(views: list[CaptureView]) -> float:
    """Colour scale top: the 99th percentile of every capture's values, 2 significant digits."""
    v = np.concatenate([cv.value for cv in views]) if views else np.zeros(1)
    top = float(np.percentile(v, 99)) if v.size else 0.0
    if top <= 0:
        return 1.0
    e = 10 ** np.floor(np.log10(top) - 1)
    return float(np.ceil(top / e) * e)


def lab_figure(
    views: list[CaptureView],
    start: int,
    marker: str,
    lc: LabCameras,
    cov: WandCoverage | None,
    colour_title: str,
    select_id: str,
) -> tuple[dict, str]:
    """(plotly figure, the script that makes it interactive) of the 3D view."""
    X = np.vstack([cv.xyz for cv in views]) if views else np.zeros((1, 3))
    centroid = X.mean(axis=0)
    depth = np.array([FRUSTUM_SHARE * np.linalg.norm(c.center - centroid) for c in lc.cams])
    cv = views[start]
    k = cv.labels.index(marker) if marker in cv.labels else 0
    data = _camera_traces(lc, depth) + _world_axes(150.0)
    data += _capture_traces(cv, k, lc.cams, colour_title, _scale_max(views))
    if cov is not None:
        data.append(_wand_trace(cov))
    layout = {
        "height": 760, "margin": {"l": 0, "r": 0, "t": 34, "b": 44},
        "title": {"text": _title(cv, k), "x": 0.01, "xanchor": "left", "font": {"size": 13}},
        "legend": {"orientation": "h", "x": 0.0, "y": 0.0, "yanchor": "top",
                   "font": {"size": 11}},
        "scene": {
            "aspectmode": "data",
            "camera": {"eye": EYE, "up": {"x": 0, "y": 0, "z": 1}},
            **{f"{a}axis": {"title": {"text": f"{a} (mm)"}, "backgroundcolor": "#f7f8fa",
                            "gridcolor": "#dde1e6", "showbackground": True} for a in "xyz"},
        },
        "updatemenus": _menus(views, start, lc, cov),
        "uirevision": "lab",
    }
    L = {
        "start": start, "marker": cv.labels[k], "select": select_id,
        "names": [c.name for c in lc.cams],
        "centres": [[round(float(v), 2) for v in c.center] for c in lc.cams],
        "captures": [v.to_js() for v in views],
        "wand": _wand_js(cov),
        "views": view_ranges(views),
    }
    script = "var L=" + json.dumps(L, separators=(",", ":")).replace("</", "<\\/") + ";" + LAB_JS
    return {"data": data, "layout": layout}, script


def _wand_js(cov: WandCoverage | None) -> dict | None:
    if cov is None:
        return None
    n = cov.seen.sum(axis=0)
    return {
        **_pts(cov.mid),
        "text": [f"wand.{k + 1}: both ends in {int(v)} cameras" for k, v in enumerate(n)],
        "all": list(range(len(cov.mid))),
        "seen": [np.flatnonzero(s).tolist() for s in cov.seen],
    }


COVERAGE_BIN_PX = 33  # the image-coverage grid: cells of this many pixels a side
COVERAGE_SCALE = [[0.0, "#f4f5f7"], [1e-6, "#fdd0a2"], [0.5, "#f16913"], [1.0, "#7f2704"]]


def _coverage_grid(uv: np.ndarray, cam: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cell centres x, y (px), counts (ny, nx)) of image points uv (N, 2) on the grid."""
    ex = np.arange(0, cam.width + COVERAGE_BIN_PX, COVERAGE_BIN_PX) - 0.5
    ey = np.arange(0, cam.height + COVERAGE_BIN_PX, COVERAGE_BIN_PX) - 0.5
    n, _, _ = np.histogram2d(uv[:, 1], uv[:, 0], bins=[ey, ex])
    return (ex[:-1] + ex[1:]) / 2, (ey[:-1] + ey[1:]) / 2, n


def _panel_axes(k: int, cols: int, rows: int, cam: Camera) -> tuple[dict, dict, float, float]:
    gap_x, gap_y = 0.03, 0.2
    w, h = (1 - gap_x * (cols - 1)) / cols, (1 - gap_y * (rows - 1)) / rows
    r, col = divmod(k, cols)
    ax = "" if k == 0 else str(k + 1)
    x0, y1 = col * (w + gap_x), 1 - r * (h + gap_y)
    common = {"showgrid": False, "zeroline": False, "tickfont": {"size": 9}, "mirror": True,
              "showline": True, "linecolor": "#999"}
    xa = {"domain": [round(max(x0, 0.0), 4), round(min(x0 + w, 1.0), 4)],
          "range": [-0.5, cam.width - 0.5], "anchor": f"y{ax}", **common}
    ya = {"domain": [round(max(y1 - h, 0.0), 4), round(min(y1, 1.0), 4)],
          "range": [cam.height - 0.5, -0.5], "anchor": f"x{ax}", **common}
    return xa, ya, x0 + w / 2, y1


def wand_image_figure(cov: WandCoverage, cams: list[Camera], cols: int = 4) -> dict:
    """How the wand's ends covered each camera's image (px, y down): counts of the ends of
    the frames whose two ends the camera sees, on a grid of COVERAGE_BIN_PX cells, one
    panel per camera; its title gives the share of the cells the wand reached."""
    rows = int(np.ceil(len(cams) / cols))
    grids = [_coverage_grid(c.project(cov.ends[cov.seen[k]].reshape(-1, 3)), c)
             for k, c in enumerate(cams)]
    top = max(float(g[2].max()) for g in grids) or 1.0
    data, layout = [], {"height": 240 * rows + 50, "showlegend": False, "annotations": [],
                        "margin": {"l": 40, "r": 10, "t": 40, "b": 30}}
    for k, (c, (x, y, n)) in enumerate(zip(cams, grids)):
        ax = "" if k == 0 else str(k + 1)
        data.append({"type": "heatmap", "x": x.round(1).tolist(), "y": y.round(1).tolist(),
                     "z": n.astype(int).tolist(), "xaxis": f"x{ax}", "yaxis": f"y{ax}",
                     "zmin": 0, "zmax": top, "colorscale": COVERAGE_SCALE,
                     "showscale": k == 0, "colorbar": {"title": {"text": "ends"},
                                                       "thickness": 10, "len": 0.8},
                     "hovertemplate": "x %{x} px, y %{y} px: %{z} ends<extra></extra>"})
        layout[f"xaxis{ax}"], layout[f"yaxis{ax}"], xm, y1 = _panel_axes(k, cols, rows, c)
        used = cov.frames_used.get(c.name)
        head = f"<b>{c.name}</b>: {100 * np.mean(n > 0):.0f} % of the image<br>"
        head += f"{int(cov.seen[k].sum())} frames seen" + (f", {used} used" if used else "")
        layout["annotations"].append({"text": head, "x": xm, "y": y1, "xref": "paper",
                                      "yref": "paper", "yanchor": "bottom", "showarrow": False,
                                      "font": {"size": 10.5}})
    return {"data": data, "layout": layout}


def camera_notes(run: Path, ev: dict) -> dict[str, str]:
    """Hover notes per camera: wand frames in the bundle and image RMS (RUN/cameras/
    report.json), centre and rotation error against truth (evaluation.json)."""
    from prs_mocap.common.io import read_json
    from prs_mocap.common.rundir import RunDir

    rep = RunDir(run).camera_report
    per = {c["camera"]: c for c in read_json(rep).get("cameras", [])} if rep.exists() else {}
    errs = ev.get("cameras", {}).get("per_camera", {})
    out = {}
    for name in set(per) | set(errs):
        r, e, bits = per.get(name, {}), errs.get(name, {}), []
        if "frames" in r:
            bits.append(f"{r['frames']} wand frames in the bundle")
        if r.get("image_rms_px") is not None:
            bits.append(f"image RMS {r['image_rms_px']:.3f} px")
        if "centre_mm" in e:
            bits.append(f"centre error {e['centre_mm']:.3f} mm vs truth")
            bits.append(f"rotation error {e['rotation_deg']:.4f} deg")
        out[name] = "<br>".join(bits)
    return out
