"""Error figures of every stage against RUN/truth (evaluation only).

- cameras: estimated vs truth camera centres (mm), orientations (deg), focal (%),
  model error (px: estimated vs exact rendered projection over the image),
  principal point and distortion errors (px)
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

from prs_mocap.calibration.api import evaluate
from prs_mocap.calibration.validation import geometry_from_parameters, truth_pose_errors
from prs_mocap.common.io import read_json, write_json
from prs_mocap.common.rundir import RunDir
from prs_mocap.cameras.model import Camera, load_cameras
from prs_mocap.rig.design import load_run_design
from prs_mocap.cameras.lens import PolynomialLens, image_grid


def _polynomial_lens(lens: dict) -> PolynomialLens:
    """The exact rendered lens of a truth camera dict's ``lens`` entry."""
    return PolynomialLens(
        np.asarray(lens["polynomial"], float), lens["pixel_mm"], *lens["principal_point_px"]
    )


def _true_lens(d: dict, cam: Camera):
    """(normalised-coordinates function of pixels, focal px, principal point) of a truth
    camera dict: its exact rendered lens when it has one, else its OpenCV model."""
    lens = d.get("lens") or {}
    if lens.get("model") == "fisheye_lens_polynomial":
        pl = _polynomial_lens(lens)
        return pl.normalized, float(lens["focal_px"]), np.array([pl.cx, pl.cy])
    f = float(lens.get("focal_px", cam.K[0, 0]))
    return cam.pixel_to_normalized, f, cam.K[:2, 2].copy()


def model_error(
    est: Camera, true_dict: dict, true_cam: Camera, grid: np.ndarray | None = None
) -> dict:
    """Estimated against true projection over a grid covering the whole image: each
    grid pixel back-projected by the true camera to its working distance (depth of
    the scene's target; the truth file's lens.working_distance_mm) and projected by
    the estimated one (intrinsics, distortion and pose, world frame).  Also the
    principal point error and the radial distortion curves' difference (px) from
    the centre out to the image corner.  ``grid``: other pixels (N, 2) than the whole image's."""
    normalized, f_true, c_true = _true_lens(true_dict, true_cam)
    W, H = true_cam.width, true_cam.height
    grid = image_grid(W, H) if grid is None else np.asarray(grid, float).reshape(-1, 2)
    z = float(
        (true_dict.get("lens") or {}).get("working_distance_mm") or np.linalg.norm(true_cam.center)
    )
    xn = normalized(grid)
    Xc = np.hstack([xn * z, np.full((len(xn), 1), z)])
    X = (Xc - true_cam.t) @ true_cam.R  # R^T (Xc - t)
    e = np.linalg.norm(est.project(X) - grid, axis=1)
    # radial distortion displacement (distorted - ideal radius) along the half-diagonal
    r_corner = float(
        np.hypot(
            max(c_true[0] + 0.5, W - 0.5 - c_true[0]), max(c_true[1] + 0.5, H - 0.5 - c_true[1])
        )
    )
    r = np.linspace(0.0, r_corner, 200)
    d_true = r - f_true * np.hypot(*normalized(c_true + np.stack([r, 0 * r], 1)).T)
    fe = est.K[0, 0]
    d_est = r - fe * np.hypot(*est.pixel_to_normalized(est.K[:2, 2] + np.stack([r, 0 * r], 1)).T)
    dd = d_est - d_true
    return {
        "model_error_px": {
            "rms": float(np.sqrt(np.mean(e**2))),
            "max": float(e.max()),
            "grid_points": int(len(grid)),
            "working_distance_mm": z,
        },
        "principal_point_error_px": float(np.hypot(*(est.K[:2, 2] - c_true))),
        "distortion_error_px": {
            "rms": float(np.sqrt(np.mean(dd**2))),
            "max": float(np.abs(dd).max()),
            "corner_true_px": float(d_true[-1]),
            "corner_estimated_px": float(d_est[-1]),
        },
    }


def true_projection(d: dict, X: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) of world points X (N, 3) mm through a truth camera dict: its exact
    rendered lens when it has one, else its OpenCV model; NaN behind the camera."""
    R, t = np.asarray(d["R"], float), np.asarray(d["t"], float)
    Xc = np.asarray(X, float) @ R.T + t
    lens = d.get("lens") or {}
    if lens.get("model") == "fisheye_lens_polynomial":
        uv = _polynomial_lens(lens).project_camera(Xc)
    else:
        uv = Camera.from_dict(d).project(X)
    uv = np.array(uv, float)
    uv[Xc[:, 2] <= 0] = np.nan
    return uv


def _rigid(G: np.ndarray, g: np.ndarray, centre: np.ndarray) -> dict:
    ang = np.degrees(np.arccos(np.clip((np.trace(G) - 1) / 2, -1.0, 1.0)))
    at_c = G @ centre + g - centre
    return {
        "rotation_deg": float(ang),
        "origin_mm": float(np.linalg.norm(g)),
        "offset_mm": np.asarray(g).tolist(),
        "G": np.asarray(G).tolist(),
        "centre_mm": np.asarray(centre).tolist(),
        "offset_at_centre_mm": float(np.linalg.norm(at_c)),
    }


def camera_pose_frame_error(estimated: list, truth: list) -> dict:
    """The common rigid motion of the estimated cameras' poses against the true ones
    (C_est = G C_true + g): rotation from their orientations (mean of R_true^T R_est =
    G^T, projected on SO(3)), translation from their centres.  Not the frame the
    measurements are in: each centre's error along its optical axis trades off with
    its focal length, and across it with its orientation, and neither moves a point
    triangulated in the working volume (``world_frame_error`` measures that)."""
    tr = {c.name: c for c in truth}
    pairs = [(c, tr[c.name]) for c in estimated if c.name in tr]
    M = sum(t.R.T @ c.R for c, t in pairs)
    U, _, Vt = np.linalg.svd(M)
    GT = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    G = GT.T
    g = np.mean([c.center - G @ t.center for c, t in pairs], axis=0)
    return _rigid(G, g, np.mean([t.center for _, t in pairs], axis=0))


def working_volume_grid(points: np.ndarray, n: int = 5) -> np.ndarray:
    """An n x n x n grid (world mm) over the bounding box of ``points`` (N, 3)."""
    lo, hi = np.min(points, axis=0), np.max(points, axis=0)
    axes = [np.linspace(a, b, n) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def world_frame_error(estimated: list, truth_dicts: list, X: np.ndarray) -> dict:
    """The frame the measurements are in: world points X (N, 3) mm (the working volume)
    imaged by the true cameras (exact rendered projection, noise-free) and triangulated
    by the estimated ones; G, g is the best rigid map X_est = G X_true + g (Umeyama).
    Reported: its angle (deg), the offset of the world origin (mm) and of the points'
    centroid (mm), and the RMS (mm) of the triangulated points before and after it
    (what is left is the estimated cameras' distortion of the measured space)."""
    from prs_mocap.common.geometry import umeyama
    from prs_mocap.reconstruction.triangulation import refine_points

    td = {d["name"]: d for d in truth_dicts}
    cams = [c for c in estimated if c.name in td]
    X = np.asarray(X, float)
    uv = np.full((len(cams), len(X), 2), np.nan)
    for i, c in enumerate(cams):
        u = true_projection(td[c.name], X)
        ok = np.all(np.isfinite(u), axis=1) & c.in_image(np.nan_to_num(u, nan=-1.0))
        uv[i, ok] = c.undistort_points(u[ok])
    keep = np.isfinite(uv[..., 0]).sum(0) >= 2
    Xe = refine_points(cams, uv[:, keep], sigma=1.0, iterations=10).X
    Xt = X[keep]
    _, R, t = umeyama(Xt, Xe, with_scale=False)  # Xe ~ R Xt + t
    out = _rigid(R, t, Xt.mean(0))
    out.update(
        {
            "points": int(keep.sum()),
            "rms_mm": float(np.sqrt(np.mean(np.sum((Xe - Xt) ** 2, axis=1)))),
            "rms_after_rigid_fit_mm": float(
                np.sqrt(np.mean(np.sum((Xe - (Xt @ R.T + t)) ** 2, axis=1)))
            ),
        }
    )
    return out


def camera_errors(estimated: list, truth: list, truth_dicts: list | None = None) -> dict:
    """Per camera: centre error (mm), rotation error (deg), focal error (%), principal
    point (px, against the OpenCV fit) and, with the truth files' dicts, the model error."""
    tr = {c.name: c for c in truth}
    td = {d["name"]: d for d in truth_dicts or []}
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
            "focal_pct": float(
                100 * max(abs(c.K[0, 0] / t.K[0, 0] - 1), abs(c.K[1, 1] / t.K[1, 1] - 1))
            ),
            "principal_px": float(np.hypot(c.K[0, 2] - t.K[0, 2], c.K[1, 2] - t.K[1, 2])),
        }
        if c.name in td:
            out[c.name].update(model_error(c, td[c.name], t))
    return out


def reconstruction_errors(run: Path, min_views_truth: int = 2) -> dict:
    """Labelled-marker 3D errors of every reconstructed capture against truth markers."""
    rec_dir, truth_dir = RunDir(run).reconstruction, RunDir(run).truth_markers_dir
    per = {}
    all_err = []
    misses = mislabels = 0
    pairs_est: list = []
    pairs_true: list = []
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
            pairs_est.append(x)
            pairs_true.append(truth[lab])
        expected = set(truth)
        vis_path = RunDir(run).truth_visibility(f.stem)
        if vis_path.exists():  # only markers that two or more cameras could see count as misses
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
            "n_labelled": len(errs),
            "rms_mm": float(np.sqrt(np.mean(e**2))) if e.size else None,
            "max_mm": float(e.max()) if e.size else None,
            "missing": miss,
            "mislabelled": bad,
            "seen_by_fewer_than_2": len(truth) - len(expected),
            "scatter_mm": rec.get("scatter_mm"),
        }
    e = np.array(all_err)
    frame = None
    if len(pairs_est) >= 3:
        # the world frame the measurements are in: best rigid map of the labelled markers to truth
        from prs_mocap.common.geometry import umeyama

        Xe, Xt = np.array(pairs_est), np.array(pairs_true)
        _, R, t = umeyama(Xe, Xt, with_scale=False)
        left = np.linalg.norm(Xe @ R.T + t - Xt, axis=1)
        frame = {
            "rotation_deg": float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))),
            "origin_mm": float(np.linalg.norm(t)),
            "rms_after_rigid_fit_mm": float(np.sqrt(np.mean(left**2))),
        }
    return {
        "world_frame": frame,
        "captures": per,
        "rms_mm": float(np.sqrt(np.mean(e**2))) if e.size else None,
        "max_mm": float(e.max()) if e.size else None,
        "misses": misses,
        "mislabels": mislabels,
    }


def manipulator_truth_points(run: Path) -> np.ndarray:
    """Every true marker of the run's manipulator captures (world mm): the working volume
    (not the wand wave's, nor the L-frame's on the floor)."""
    pts = []
    d = RunDir(run).truth_markers_dir
    for f in sorted(d.glob("*.json")) if d.is_dir() else []:
        if f.stem.startswith(("wand", "lframe")):
            continue
        pts += list(read_json(f, "truth markers")["markers"].values())
    return np.array(pts, float).reshape(-1, 3)


def evaluate_run(run: Path) -> dict:
    """Every stage's error figures that the run has produced."""
    out: dict = {}
    est, tru = RunDir(run).estimated_cameras, RunDir(run).truth_cameras
    if est.exists() and tru.exists():
        cams_est, cams_true, true_dicts = (
            load_cameras(est),
            load_cameras(tru),
            read_json(tru, "truth cameras"),
        )
        ce = camera_errors(cams_est, cams_true, true_dicts)
        out["cameras"] = {
            "per_camera": ce,
            **{
                f"max_{k}": max(v[k] for v in ce.values())
                for k in ("centre_mm", "rotation_deg", "focal_pct")
            },
        }
        vol = manipulator_truth_points(run)
        if len(vol):
            out["cameras"]["world_frame"] = world_frame_error(
                cams_est, true_dicts, working_volume_grid(vol)
            )
        out["cameras"]["camera_pose_frame"] = camera_pose_frame_error(cams_est, cams_true)
        if ce and all("model_error_px" in v for v in ce.values()):
            out["cameras"]["max_model_error_px"] = max(
                v["model_error_px"]["rms"] for v in ce.values()
            )
            out["cameras"]["max_model_error_max_px"] = max(
                v["model_error_px"]["max"] for v in ce.values()
            )
            out["cameras"]["max_principal_point_error_px"] = max(
                v["principal_point_error_px"] for v in ce.values()
            )
            out["cameras"]["max_distortion_error_px"] = max(
                v["distortion_error_px"]["max"] for v in ce.values()
            )
    if RunDir(run).reconstruction.is_dir():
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
                if (key in ("s_p", "s_r") and j == int(np.argmax(np.abs(tru)))) or (
                    key == "A" and j == 1
                ):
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
    # l and r_p do not depend on the world frame: an error of the L-frame's pose (common
    # to every capture, outside the fit's covariance) cannot enter their z
    zf = np.array([v for n, v in zip(names, z) if n.startswith("l[") or n == "r_p"])
    return {
        "rms": float(np.sqrt(np.mean(z**2))),
        "max_abs": float(np.abs(z[k])),
        "worst": names[k],
        "n": int(z.size),
        "per_parameter": dict(zip(names, z.round(3).tolist())),
        "frame_free": {
            "rms": float(np.sqrt(np.mean(zf**2))) if zf.size else None,
            "max_abs": float(np.abs(zf).max()) if zf.size else None,
            "n": int(zf.size),
        },
    }


def true_joint_centres(run: Path, truth: dict) -> dict[str, np.ndarray]:
    """{capture: (3, 3) true spherical joint centres (world mm)} from truth/poses.json."""
    poses_path = RunDir(run).truth_poses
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
    models = {
        "nominal": design.geometry,
        "calibrated": geometry_from_parameters(params, design.geometry),
    }
    return {k: truth_pose_errors(g, joints, val) for k, g in models.items()}


def evaluate_all(run: Path) -> dict:
    """Stage errors plus each method's parameter errors; writes RUN/results/evaluation.json."""
    ev = evaluate_run(run)
    truth_path = RunDir(run).truth_parameters
    if truth_path.exists():
        truth = read_json(truth_path, "truth parameters")
        for f in sorted(RunDir(run).results.glob("parameters_*.json")):
            method = f.stem.removeprefix("parameters_")
            params = read_json(f, "parameters")
            entry = {"errors": evaluate(params, truth)}
            if "validation" in params:
                entry["validation"] = params["validation"]
            ne = normalised_errors(params, truth)
            if ne:
                entry["normalised_error"] = ne
            if params.get("camera_term") and params.get("standard_errors_markers"):
                # the same errors over the markers-only SEs: what the cameras' term changes
                ne_m = normalised_errors(
                    {**params, "standard_errors": params["standard_errors_markers"]}, truth
                )
                entry["normalised_error_markers_only"] = {
                    k: ne_m[k] for k in ("rms", "max_abs", "worst", "n")
                }
            vt = validation_against_truth(run, params, truth)
            if vt:
                entry["validation_truth"] = vt
            ev.setdefault("calibration", {})[method] = entry
    write_json(RunDir(run).evaluation, ev)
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
            from prs_mocap.reports.tables import format_evaluation

            print(format_evaluation(ev))
        return 0

    e.set_defaults(func=_ev)
