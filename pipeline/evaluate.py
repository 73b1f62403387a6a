"""Error figures of every stage against RUN/truth (evaluation only).

- cameras: estimated vs truth camera centres (mm), orientations (deg), focal (%)
- reconstruction: per capture, 3D error of labelled markers (mm), misses
  (markers that two or more cameras see, by Blender's ray casts in
  truth/visibility, not reconstructed), mislabels (a label placed on a point
  nearer another marker's truth than its own)
- calibration: parameter errors of each method's parameters file
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from calibration.api import evaluate
from calibration.validation import geometry_from_parameters, truth_pose_errors
from reconstruction.camera import load_cameras
from rig.design import load_run_design

from .fileio import read_json, write_json


def camera_errors(estimated: list, truth: list) -> dict:
    """Per camera: centre error (mm), rotation error (deg), focal error (%), principal point (px)."""
    tr = {c.name: c for c in truth}
    out = {}
    for c in estimated:
        t = tr.get(c.name)
        if t is None:
            continue
        dR = c.R @ t.R.T
        ang = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1.0, 1.0)))
        out[c.name] = {
            "centre_mm": float(np.linalg.norm(c.center - t.center)),
            "rotation_deg": float(ang),
            "focal_pct": float(100 * max(abs(c.K[0, 0] / t.K[0, 0] - 1), abs(c.K[1, 1] / t.K[1, 1] - 1))),
            "principal_px": float(np.hypot(c.K[0, 2] - t.K[0, 2], c.K[1, 2] - t.K[1, 2])),
        }
    return out


def reconstruction_errors(run: Path, min_views_truth: int = 2) -> dict:
    """Labelled-marker 3D errors of every reconstructed capture against truth markers."""
    rec_dir, truth_dir = run / "reconstruction", run / "truth" / "markers"
    per = {}
    all_err = []
    misses = mislabels = 0
    for f in sorted(rec_dir.glob("*.json")):
        if f.name in ("masks.json", "cameras_used.json"):
            continue
        rec = read_json(f, "reconstruction")
        tp = truth_dir / f.name
        if not tp.exists():
            continue
        truth = {k: np.asarray(v) for k, v in read_json(tp, "truth markers")["markers"].items()}
        labels = list(truth)
        T = np.array([truth[k] for k in labels])
        errs, bad = [], []
        for lab, m in rec["markers"].items():
            x = np.asarray(m["xyz"])
            if lab not in truth:
                bad.append(lab)
                continue
            nearest = labels[int(np.argmin(np.linalg.norm(T - x, axis=1)))]
            if nearest != lab:
                bad.append(lab)
            errs.append(float(np.linalg.norm(x - truth[lab])))
        expected = set(truth)
        vis_path = run / "truth" / "visibility" / f.name
        if vis_path.exists():     # only markers that two or more cameras could see count as misses
            seen: dict[str, int] = {}
            for labs in read_json(vis_path, "truth visibility")["cameras"].values():
                for lab in labs:
                    seen[lab] = seen.get(lab, 0) + 1
            expected = {lab for lab in truth if seen.get(lab, 0) >= min_views_truth}
        miss = sorted(expected - set(rec["markers"]))
        misses += len(miss)
        mislabels += len(bad)
        all_err += errs
        e = np.array(errs) if errs else np.zeros(0)
        per[rec["capture"]] = {
            "n_labelled": len(errs), "rms_mm": float(np.sqrt(np.mean(e ** 2))) if e.size else None,
            "max_mm": float(e.max()) if e.size else None, "missing": miss, "mislabelled": bad,
            "seen_by_fewer_than_2": len(truth) - len(expected),
            "scatter_mm": rec.get("scatter_mm"),
        }
    e = np.array(all_err)
    return {
        "captures": per,
        "rms_mm": float(np.sqrt(np.mean(e ** 2))) if e.size else None,
        "max_mm": float(e.max()) if e.size else None,
        "misses": misses, "mislabels": mislabels,
    }


def evaluate_run(run: Path) -> dict:
    """Every stage's error figures that the run has produced."""
    out: dict = {}
    est, tru = run / "cameras" / "estimated.json", run / "truth" / "cameras.json"
    if est.exists() and tru.exists():
        ce = camera_errors(load_cameras(est), load_cameras(tru))
        out["cameras"] = {"per_camera": ce, **{
            f"max_{k}": max(v[k] for v in ce.values()) for k in ("centre_mm", "rotation_deg", "focal_pct")}}
    if (run / "reconstruction").is_dir():
        out["reconstruction"] = reconstruction_errors(run)
    return out


def normalised_errors(params: dict, truth: dict) -> dict | None:
    """(estimate - truth) / standard error over the first-order parameters: the
    components of A (but y, 0 by definition), S, l, r_p, and of s_p and s_r across
    each vector (its component along itself is second order).  None without SEs."""
    se = params.get("standard_errors")
    if not se:
        return None
    z, names = [], []
    for key in ("s_p", "s_r", "A", "S"):
        for i in range(3):
            est, tru, s_ = (np.asarray(d[key][i], float) for d in (params, truth, se))
            for j in range(3):
                if (key in ("s_p", "s_r") and j == int(np.argmax(np.abs(tru)))) or (key == "A" and j == 1):
                    continue
                if s_[j] > 0:
                    z.append((est[j] - tru[j]) / s_[j])
                    names.append(f"{key}[{i}].{'xyz'[j]}")
    for i in range(3):
        if se["l"][i] > 0:
            z.append((params["l"][i] - truth["l"][i]) / se["l"][i])
            names.append(f"l[{i}]")
    if se["r_p"] > 0:
        z.append((params["r_p"] - truth["r_p"]) / se["r_p"])
        names.append("r_p")
    z = np.asarray(z)
    k = int(np.argmax(np.abs(z)))
    return {"rms": float(np.sqrt(np.mean(z ** 2))), "max_abs": float(np.abs(z[k])), "worst": names[k],
            "n": int(z.size), "per_parameter": dict(zip(names, z.round(3).tolist()))}


def true_joint_centres(run: Path, truth: dict) -> dict[str, np.ndarray]:
    """{capture: (3, 3) true spherical joint centres (world mm)} from truth/poses.json."""
    poses_path = run / "truth" / "poses.json"
    if not poses_path.exists():
        return {}
    b = np.asarray(truth["as_built"]["joint_platform"], float)
    out = {}
    for cid, bodies in read_json(poses_path, "truth poses").items():
        if "platform" in bodies:
            T = np.asarray(bodies["platform"], float)
            out[cid] = b @ T[:3, :3].T + T[:3, 3]
    return out


def validation_against_truth(run: Path, params: dict, truth: dict) -> dict | None:
    """Nominal and calibrated models' platform poses on the validation captures against
    the TRUE poses (world frame), position and orientation of the joint frame."""
    design = load_run_design(run)
    val = [c for c in design.captures if c.kind == "validation"]
    joints = true_joint_centres(run, truth)
    if not val or not any(c.id in joints for c in val):
        return None
    models = {"nominal": design.geometry, "calibrated": geometry_from_parameters(params, design.geometry)}
    return {k: truth_pose_errors(g, joints, val) for k, g in models.items()}


def evaluate_all(run: Path) -> dict:
    """Stage errors plus each method's parameter errors; writes RUN/results/evaluation.json."""
    ev = evaluate_run(run)
    truth_path = run / "truth" / "parameters.json"
    if truth_path.exists():
        truth = read_json(truth_path, "truth parameters")
        for f in sorted((run / "results").glob("parameters_*.json")):
            method = f.stem.removeprefix("parameters_")
            params = read_json(f, "parameters")
            entry = {"errors": evaluate(params, truth)}
            if "validation" in params:
                entry["validation"] = params["validation"]
            ne = normalised_errors(params, truth)
            if ne:
                entry["normalised_error"] = ne
            vt = validation_against_truth(run, params, truth)
            if vt:
                entry["validation_truth"] = vt
            ev.setdefault("calibration", {})[method] = entry
    write_json(run / "results" / "evaluation.json", ev)
    return ev


def register(sub: argparse._SubParsersAction) -> None:
    e = sub.add_parser("evaluate", help="errors of every stage against RUN/truth")
    e.add_argument("run", type=Path)
    e.add_argument("--json", action="store_true")

    def _ev(a):
        ev = evaluate_all(a.run)
        if a.json:
            print(json.dumps(ev, indent=1))
        else:
            from .tables import format_evaluation
            print(format_evaluation(ev))
        return 0

    e.set_defaults(func=_ev)
