"""The run report's interactive 3D view of the lab (plotly, element id ``lab-3d``).

What it shows (world frame of the markers, mm):
- the cameras with their view frusta: the estimated ones (RUN/cameras/estimated.json,
  else the truth's) and, where RUN/truth exists, the true ones (dashed);
- at a chosen capture of the plan (the view's capture menu): the manipulator's bodies,
  by forward kinematics of the design geometry at the capture's commanded q
  (RUN/design.toml; from the labelled markers when the design has no pose there), and
  the labelled markers coloured by their 3D error against truth where the capture has
  truth markers, else by their standard error (sqrt(tr cov / 3), the reconstruction's cov);
- the rays of a chosen marker (click one, or pick it in the menu below the view) into
  each camera that saw it: the reconstruction's ``views`` where it has them, else the
  estimated cameras the marker projects into;
- the wand's coverage per camera (the wand menu): the calibration wave's wand positions
  (RUN/truth/markers/wand.*: the camera calibration keeps per camera only the count of
  frames it used, in RUN/cameras/report.json) that each camera sees both ends of.

The page's URL hash picks the state: ``#capture=phase2.1.3&marker=leg1.2&eye=1.4,-1.2,0.7
&wand=cam3`` (eye: plotly's scene camera eye, in units of the scene's box).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prs_mocap.cameras.model import Camera
from prs_mocap.common.io import read_json
from prs_mocap.common.rundir import RunDir
from prs_mocap.rig.bodies import body_names
from prs_mocap.rig.design import DesignError
from prs_mocap.rig.kinematics import UnreachablePose, forward, joint_centres

FRUSTUM_SHARE = 0.25  # frustum depth: this share of a camera's distance to the markers
AXIS_HALF_MM = 40.0  # drawn half-length of a revolute axis
ERROR_SCALE = [[0.0, "#1a9850"], [0.5, "#fee08b"], [1.0, "#d73027"]]


def _pts(a) -> dict:
    """{x, y, z} lists of points (N, 3) mm, NaN rows as gaps (None), 0.01 mm."""
    a = np.asarray(a, float).reshape(-1, 3)
    cols = []
    for k in range(3):
        cols.append([None if not math.isfinite(v) else round(float(v), 2) for v in a[:, k]])
    return dict(zip("xyz", cols))


def _polylines(lines: list[np.ndarray]) -> np.ndarray:
    """Polylines (each (k, 3)) joined into one array with a NaN row after each."""
    gap = np.full((1, 3), np.nan)
    return np.vstack([np.vstack([np.asarray(p, float), gap]) for p in lines] or [gap])


def frustum(cam: Camera, depth_mm: float) -> np.ndarray:
    """The camera's view pyramid to ``depth_mm`` along its axis (polylines, world mm):
    the image corners back-projected through its lens (distortion included)."""
    W, H = cam.width, cam.height
    uv = np.array([[-0.5, -0.5], [W - 0.5, -0.5], [W - 0.5, H - 0.5], [-0.5, H - 0.5]])
    xn = cam.pixel_to_normalized(uv)
    corners = (np.hstack([xn, np.ones((4, 1))]) * depth_mm - cam.t) @ cam.R  # R^T (Xc - t)
    C = cam.center
    return _polylines([np.vstack([corners, corners[:1]])] + [np.stack([C, c]) for c in corners])


def design_bodies(geom, q) -> np.ndarray:
    """Polylines of the manipulator at commanded q (3,) mm by the geometry's forward
    kinematics: rail travel, revolute axis at the carriage, leg, platform triangle."""
    q = np.asarray(q, float)
    S = joint_centres(geom, forward(geom, q, check=False))
    lines = []
    for i, leg in enumerate(geom.legs):
        c = leg.axis_point(q[i])
        lines.append(np.stack([leg.axis_point(geom.q_min), leg.axis_point(geom.q_max)]))
        lines.append(np.stack([c - AXIS_HALF_MM * leg.axis_dir, c + AXIS_HALF_MM * leg.axis_dir]))
        lines.append(np.stack([c, S[i]]))
    lines.append(np.vstack([S, S[:1]]))
    return _polylines(lines)


def marker_bodies(markers: dict[str, np.ndarray]) -> np.ndarray:
    """Polylines through each body's labelled markers (labels '<body>.<k>'), the
    platform's closed: the manipulator as the markers show it."""
    lines = []
    for body in body_names():
        pts = [markers[k] for k in sorted(markers) if k.split(".")[0] == body]
        if len(pts) >= 2:
            lines.append(np.vstack(pts + pts[:1] if body == "platform" and len(pts) > 2 else pts))
    return _polylines(lines)


@dataclass
class CaptureView:
    """One capture in the view: labelled markers (world mm), their colour value and
    hover text, the cameras (indices) that saw each, and the bodies' polylines."""

    id: str
    labels: list[str]
    xyz: np.ndarray
    value: np.ndarray
    text: list[str]
    views: list[list[int]]
    bodies: np.ndarray

    def to_js(self) -> dict:
        return {
            "id": self.id,
            "labels": self.labels,
            **_pts(self.xyz),
            "c": [round(float(v), 5) for v in self.value],
            "text": self.text,
            "views": self.views,
            "bodies": _pts(self.bodies),
        }


def _views(m: dict, X: np.ndarray, cams: list[Camera]) -> list[int]:
    """Indices of the cameras that saw a marker: its record's views, else those it
    projects into (in front of the camera, inside the image)."""
    names = [c.name for c in cams]
    if m.get("views"):
        return [names.index(v) for v in m["views"] if v in names]
    out = []
    for k, c in enumerate(cams):
        uv = c.project(X[None])
        if np.all(np.isfinite(uv)) and c.in_image(uv)[0]:
            out.append(k)
    return out


def _marker_text(lab: str, err: float | None, se: float, m: dict, views: list[str]) -> str:
    e = f"error {err:.4f} mm vs truth, " if err is not None else ""
    rms = f"<br>reprojection RMS {m['rms_px']:.4f} px" if "rms_px" in m else ""
    return f"<b>{lab}</b><br>{e}SE {se:.4f} mm<br>{len(views)} views: {' '.join(views)}{rms}"


def capture_view(run: Path, design, cid: str, cams: list[Camera]) -> CaptureView:
    """The view of one reconstructed capture (RUN/reconstruction/<cid>.json)."""
    rd = RunDir(run)
    rec = read_json(rd.reconstructed(cid), "reconstruction")["markers"]
    tp = rd.truth_markers(cid)
    truth = read_json(tp, "truth markers")["markers"] if tp.exists() else None
    labels = sorted(rec)
    X = np.array([rec[k]["xyz"] for k in labels], float).reshape(-1, 3)
    value, text, views = [], [], []
    for lab, x in zip(labels, X):
        m = rec[lab]
        se = math.sqrt(max(np.trace(np.asarray(m["cov"], float)) / 3, 0.0)) if "cov" in m else 0.0
        err = float(np.linalg.norm(x - truth[lab])) if truth and lab in truth else None
        v = _views(m, x, cams)
        views.append(v)
        value.append(err if truth is not None else se)
        text.append(_marker_text(lab, err, se, m, [cams[k].name for k in v]))
    # a label the truth does not have (a mislabel) takes the worst colour
    value = np.array([np.nan if v is None else v for v in value], float)
    value[~np.isfinite(value)] = np.nanmax(value, initial=0.0)
    try:
        bodies = design_bodies(design.geometry, design.capture(cid).q)
    except (UnreachablePose, DesignError):  # not a capture of the plan, or no pose there
        bodies = marker_bodies(dict(zip(labels, X)))
    return CaptureView(cid, labels, X, value, text, views, bodies)


@dataclass
class WandCoverage:
    """The wand wave's positions (midpoints, world mm) and which cameras see both ends."""

    mid: np.ndarray  # (F, 3)
    ends: np.ndarray  # (F, 2, 3)
    seen: np.ndarray  # (C, F) bool
    frames_used: dict[str, int]


def _frame_number(p: Path) -> int:
    k = p.stem.split(".")[-1]
    return int(k) if k.isdigit() else -1


def wand_coverage(run: Path, cams: list[Camera]) -> WandCoverage | None:
    """The wand's true positions (RUN/truth/markers/wand.<k>.json) projected through
    ``cams``; None without them."""
    d = RunDir(run).truth_markers_dir
    files = sorted(d.glob("wand.*.json"), key=_frame_number) if d.is_dir() else []
    ends = []
    for f in files:
        m = read_json(f, "truth markers")["markers"]
        if len(m) == 2:
            ends.append(list(m.values()))
    if not ends:
        return None
    E = np.asarray(ends, float)
    seen = np.zeros((len(cams), len(E)), bool)
    for k, c in enumerate(cams):
        uv = c.project(E.reshape(-1, 3))
        ok = np.all(np.isfinite(uv), axis=1) & c.in_image(np.nan_to_num(uv, nan=-1e9))
        seen[k] = ok.reshape(-1, 2).all(axis=1)
    rep = RunDir(run).camera_report
    used = (
        {c["camera"]: int(c["frames"]) for c in read_json(rep, "camera report").get("cameras", [])}
        if rep.exists()
        else {}
    )
    return WandCoverage(E.mean(axis=1), E, seen, used)
