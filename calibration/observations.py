"""Observations: what the calibration is allowed to see.

Per capture, labelled marker centres in the world (= base) frame, mm, and
optionally each marker's 3x3 covariance (mm^2).  The capture schedule
(ids, kinds, sessions, *commanded* q) travels separately as a list of
:class:`prs_mocap.rig.schedules.Capture`.

Two loaders, one per file schema (docs/user-guide.md):

- :func:`load_reconstruction`: ``RUN/reconstruction/<capture>.json`` =
  ``{"capture", "markers": {label: {"xyz", "cov", "n_views", "rms_px"}}, "unlabelled"}``
- :func:`load_exact_markers`: truth marker files ``{"capture", "markers": {label: [x, y, z]}}``

The caller (the pipeline) decides which directory to read; these functions
never look for RUN/truth themselves.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import numpy as np

from prs_mocap.common.errors import MissingFileError, RunFileError


def body_of(label: str) -> str:
    """Body name of a marker label (``leg2.3`` -> ``leg2``)."""
    return label.split(".", 1)[0]


@dataclass
class Observations:
    """Labelled marker observations.

    markers: {capture_id: {label: (3,) world xyz, mm}}
    cov: {capture_id: {label: (3, 3) covariance, mm^2}} or None (unweighted)
    views: {capture_id: {label: (camera names, their centroid sigmas px)}} or None:
    the views each marker was triangulated from (image route only; a C3D trial
    has no per-view record), for the cameras' own uncertainty
    (calibration/camera_term.py)
    """

    markers: dict[str, dict[str, np.ndarray]]
    cov: dict[str, dict[str, np.ndarray]] | None = None
    source: str = ""
    meta: dict = field(default_factory=dict)
    views: dict[str, dict[str, tuple[tuple[str, ...], np.ndarray]]] | None = None

    @property
    def captures(self) -> list[str]:
        return list(self.markers)

    def labels(self, capture: str, body: str | None = None) -> list[str]:
        """Labels observed in ``capture`` (of ``body`` only when given), sorted by marker index."""
        labs = [
            lab for lab in self.markers.get(capture, {}) if body is None or body_of(lab) == body
        ]
        return sorted(labs, key=_label_key)

    def body_points(
        self, capture: str, body: str, labels: Iterable[str] | None = None
    ) -> np.ndarray:
        """(n, 3) positions (mm) of ``body``'s markers in ``capture`` (in ``labels`` order if
        given)."""
        m = self.markers[capture]
        labs = self.labels(capture, body) if labels is None else list(labels)
        return np.array([m[lab] for lab in labs], dtype=float).reshape(-1, 3)

    def subset(self, captures: Iterable[str]) -> "Observations":
        ids = [c for c in captures if c in self.markers]
        cov = None if self.cov is None else {c: self.cov[c] for c in ids if c in self.cov}
        views = None if self.views is None else {c: self.views[c] for c in ids if c in self.views}
        return Observations(
            {c: self.markers[c] for c in ids}, cov, self.source, dict(self.meta), views
        )


def _label_key(label: str) -> tuple:
    body, _, j = label.partition(".")
    return (body, int(j) if j.isdigit() else j)


def _paths(src: str | Path | Iterable[str | Path]) -> list[Path]:
    if isinstance(src, (str, Path)):
        p = Path(src)
        if p.is_dir():
            return sorted(p.glob("*.json"))
        return [p]
    return [Path(s) for s in src]


def _read(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise MissingFileError(f"{path}: marker file not found") from None
    except json.JSONDecodeError as e:
        raise RunFileError(f"{path}: marker file is not valid JSON ({e})") from None
    if not isinstance(data, dict) or "markers" not in data:
        raise RunFileError(f"{path}: expected an object with 'capture' and 'markers'")
    return data


def load_reconstruction(
    src: str | Path | Iterable[str | Path], captures: Iterable[str] | None = None
) -> Observations:
    """Observations (with covariances) from reconstruction files: a directory or paths.

    ``captures``: keep only these capture ids (e.g. the manipulator captures,
    not ``wand``/``lframe``).  A marker without ``cov`` gets none; if no marker
    of any capture has a covariance the result is unweighted (``cov`` None).
    """
    keep = None if captures is None else set(captures)
    markers: dict[str, dict[str, np.ndarray]] = {}
    covs: dict[str, dict[str, np.ndarray]] = {}
    views: dict[str, dict] = {}
    for p in _paths(src):
        d = _read(p)
        cid = d.get("capture", p.stem)
        if keep is not None and cid not in keep:
            continue
        mk, cv, vw = {}, {}, {}
        for lab, rec in d["markers"].items():
            xyz = np.asarray(rec["xyz"] if isinstance(rec, dict) else rec, dtype=float)
            if xyz.shape != (3,) or not np.all(np.isfinite(xyz)):
                raise RunFileError(f"{p}: marker {lab!r}: expected 3 finite coordinates")
            mk[lab] = xyz
            if isinstance(rec, dict) and rec.get("cov") is not None:
                c = np.asarray(rec["cov"], dtype=float)
                if c.shape != (3, 3):
                    raise RunFileError(f"{p}: marker {lab!r}: cov must be 3x3")
                cv[lab] = c
            if isinstance(rec, dict) and rec.get("views") is not None:
                names, sig = rec["views"], np.asarray(rec.get("view_sigma_px", []), dtype=float)
                if (
                    not isinstance(names, list)
                    or sig.shape != (len(names),)
                    or len(names) < 2
                    or not np.all(np.isfinite(sig) & (sig > 0))
                ):
                    raise RunFileError(
                        f"{p}: marker {lab!r}: 'views' must list >= 2 cameras and "
                        f"'view_sigma_px' one positive sigma per view"
                    )
                vw[lab] = (tuple(str(n) for n in names), sig)
        markers[cid] = mk
        if cv:
            covs[cid] = cv
        if vw:
            views[cid] = vw
    src_name = str(src) if isinstance(src, (str, Path)) else "files"
    return Observations(markers, covs or None, source=src_name, views=views or None)


def load_exact_markers(
    src: str | Path | Iterable[str | Path], captures: Iterable[str] | None = None
) -> Observations:
    """Observations (unweighted) from exact marker files
    ``{"capture", "markers": {label: [x,y,z]}}``."""
    obs = load_reconstruction(src, captures)
    obs.cov = None
    return obs


def from_arrays(
    capture_ids: Iterable[str],
    labels: Iterable[str],
    xyz: np.ndarray,
    cov: np.ndarray | None = None,
) -> Observations:
    """Observations from a (C, N, 3) array (mm) and optional (C, N, 3, 3) covariances."""
    ids, labs = list(capture_ids), list(labels)
    xyz = np.asarray(xyz, dtype=float)
    markers = {c: {lab: xyz[k, n].copy() for n, lab in enumerate(labs)} for k, c in enumerate(ids)}
    covs = None
    if cov is not None:
        covs = {
            c: {lab: np.asarray(cov[k, n], dtype=float) for n, lab in enumerate(labs)}
            for k, c in enumerate(ids)
        }
    return Observations(markers, covs)
