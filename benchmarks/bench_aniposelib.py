"""Ours side by side with aniposelib 0.8.0: triangulation, and camera calibration.

Mode ``triangulation`` (default): our triangulation against aniposelib's
CameraGroup.triangulate.  Same 2D observations for both: the default scene's eight
cameras (prs_mocap.lab.jobs.nominal_camera for every camera of
scenes/vandriel2009.toml), the scene's marker set at capture phase1.3 (24 markers),
projected into every camera with Gaussian centroid noise (default 0.03 px, the
per-frame centroid noise of the default sensor), for n_frames independent noise
draws.  Prints per method the 3D RMS and max error against the true marker centres
(mm), the time (ms, us per point) and both relative to ours (DLT + Gauss-Newton).

Mode ``calibration``: our camera calibration (cameras/calibration: wand bundle and
L-frame, and the cameras' covariance: everything `prs-mocap calibrate-cameras` does
after the blob detection) against aniposelib's CameraGroup.bundle_adjust_iter, on
the wand observations our stage takes from a run's renders (default runs/default,
made with `prs-mocap run scenes/vandriel2009.toml` when it has none; a run of
`prs-mocap render-calibration` is enough).
aniposelib starts from the nominal cameras of RUN/design.toml (poses and lenses as
designed); ours starts from the nominal lenses only (no pose), as the stage does.
aniposelib gets the wand frames as point tracks (two points per frame, labelled
across cameras by epipolar geometry of the nominal cameras) and its defaults; its
scale is set afterwards the way a user would, by the median triangulated wand
length.  Both camera sets are then brought to the truth frame by the similarity
(rotation, translation, scale) that best maps their centres onto the true ones, and
compared against RUN/truth/cameras.json (truth enters the evaluation only): model
error over the whole image (px RMS; the exact rendered lens at the working
distance), principal point (px), centre (mm), rotation (deg), focal (%), and the
3D error of every wand marker triangulated with them (mm).  Times: the wall time
of one call each, alternating over --repeat rounds (aniposelib after a warm-up
call that compiles its numba code), and their ratio.

aniposelib pulls opencv-contrib-python, numba, jax and pandas, which clash with
opencv-python-headless in the main venv, so it lives in its own venv
(.venv-bench, created on first use unless --no-setup) and runs in a subprocess;
inputs and results go via .npz.  Ours runs with one BLAS thread, as `prs-mocap` does
(common/blas.py); aniposelib's child with the user's environment.  Timings are
measured inside each process, so subprocess start-up and jax/numba compilation are
not counted (the first triangulation call, with compilation, is printed separately).

    .venv/bin/python benchmarks/bench_aniposelib.py [--frames 200] [--noise 0.03] [--repeat 3]
        [--no-setup]
    .venv/bin/python benchmarks/bench_aniposelib.py --mode calibration [--run runs/default]
        [--repeat 1] [--no-setup]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import textwrap
import time

from prs_mocap.common.blas import pin_blas_threads

USER_ENV = dict(os.environ)  # aniposelib's child runs as its user would run it
pin_blas_threads()  # ours as `prs-mocap` runs it (before numpy loads: common/blas.py)

import numpy as np  # noqa: E402

from prs_mocap.lab.jobs import Lab, nominal_camera  # noqa: E402
from prs_mocap.reconstruction.triangulation import refine_points, triangulate_dlt  # noqa: E402
from prs_mocap.rig.scene import load_scene  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BENCH_VENV = os.path.join(ROOT, ".venv-bench")
BENCH_PY = os.path.join(BENCH_VENV, "bin", "python")
REQUIREMENTS = ["aniposelib==0.8.0", "numpy==1.26.4", "scipy"]

CHILD = textwrap.dedent(r'''
    import sys, time
    import numpy as np
    from aniposelib.cameras import Camera, CameraGroup
    d = np.load(sys.argv[1])
    fields = zip(d["names"], d["size"], d["K"], d["dist"], d["rvec"], d["tvec"])
    cams = [Camera(name=str(n), size=tuple(int(v) for v in s), matrix=K, dist=dist, rvec=rv,
                   tvec=tv) for n, s, K, dist, rv, tv in fields]
    cg = CameraGroup(cams)
    pts = d["uv"]  # (C, N, 2) distorted px
    repeat = int(d["repeat"])
    out = {}
    for fast in (False, True):
        t = time.perf_counter()
        try:
            # the first call includes jax's compilation
            cg.triangulate(pts, undistort=True, progress=False, fast=fast)
        except TypeError:
            continue  # no `fast` option in this version
        out[f"t_first{int(fast)}"] = time.perf_counter() - t
        best = np.inf
        for _ in range(repeat):
            t = time.perf_counter()
            X = cg.triangulate(pts, undistort=True, progress=False, fast=fast)
            best = min(best, time.perf_counter() - t)
        out[f"X_fast{int(fast)}"] = X
        out[f"t_fast{int(fast)}"] = best
    import aniposelib
    out["version"] = getattr(aniposelib, "__version__", "0.8.0")
    np.savez(sys.argv[2], **out)
''')


def ensure_bench_venv(setup: bool) -> None:
    if os.path.exists(BENCH_PY):
        return
    if not setup:
        sys.exit(f"{BENCH_PY} missing: run without --no-setup to create it")
    print(
        f"creating {BENCH_VENV} (python3.11 -m venv; pip install {' '.join(REQUIREMENTS)}) ...",
        flush=True,
    )
    subprocess.run(["python3.11", "-m", "venv", BENCH_VENV], check=True)
    subprocess.run([BENCH_PY, "-m", "pip", "install", "-q", *REQUIREMENTS], check=True)


def observations(n_frames: int, noise_px: float, seed: int = 0):
    """Cameras, truth points (F*N, 3) and noisy distorted pixels (C, F*N, 2)."""
    scene = load_scene(os.path.join(ROOT, "scenes", "vandriel2009.toml"))
    cams = [nominal_camera(spec, scene) for spec in scene.cameras.camera]
    lab = Lab.from_scene(scene)
    X = lab.markers.world(lab.transforms(lab.capture("phase1.3")))
    Xt = np.tile(X, (n_frames, 1))
    rng = np.random.default_rng(seed)
    uv = np.stack([c.project(Xt) for c in cams])
    uv = uv + rng.normal(0.0, noise_px, uv.shape)
    seen = np.stack([c.in_image(u) for c, u in zip(cams, uv)])
    if not seen.all():
        uv[~seen] = np.nan
    return cams, X, Xt, uv


def rms3(X, Xt):
    e = np.linalg.norm(X - Xt, axis=1)
    return float(np.sqrt(np.nanmean(e**2))), float(np.nanmax(e))


def time_ours(cams, uv, noise, repeat):
    """{method: (points (N, 3) mm, best seconds)} of our triangulation: distorted ->
    ideal px, then DLT and Gauss-Newton (what reconstruction/ does)."""
    ours = {}
    for name, fn in (
        ("ours DLT", lambda ideal: triangulate_dlt(cams, ideal)),
        (
            "ours DLT+GN (refine_points)",
            lambda ideal: refine_points(cams, ideal, sigma=noise, iterations=4).X,
        ),
    ):
        fn(np.stack([c.undistort_points(u[:10]) for c, u in zip(cams, uv)]))  # warm-up
        best = np.inf
        for _ in range(repeat):
            t = time.perf_counter()
            ideal = np.stack([c.undistort_points(u) for c, u in zip(cams, uv)])
            Xo = fn(ideal)
            best = min(best, time.perf_counter() - t)
        ours[name] = (Xo, best)
    return ours


def run_child(script: str, **arrays) -> dict:
    """Run ``script`` with the .venv-bench Python on ``arrays`` (an .npz in, an .npz out)."""
    with tempfile.TemporaryDirectory(prefix="bench_anipose_") as tmp:
        fin, fout = os.path.join(tmp, "in.npz"), os.path.join(tmp, "out.npz")
        np.savez(fin, **arrays)
        path = os.path.join(tmp, "child.py")
        with open(path, "w") as fh:
            fh.write(script)
        env = dict(USER_ENV, PYTHONWARNINGS="ignore")
        subprocess.run([BENCH_PY, path, fin, fout], check=True, env=env, cwd=tmp)
        return dict(np.load(fout))


def time_aniposelib(cams, uv, repeat):
    """{method: (points, best seconds)} of aniposelib in the .venv-bench child; prints the
    first call's time (jax compilation included)."""
    from scipy.spatial.transform import Rotation

    res = run_child(
        CHILD,
        names=np.array([c.name for c in cams]),
        size=np.array([[c.width, c.height] for c in cams]),
        K=np.stack([c.K for c in cams]),
        dist=np.stack([c.dist for c in cams]),
        rvec=np.stack([Rotation.from_matrix(c.R).as_rotvec() for c in cams]),
        tvec=np.stack([c.t for c in cams]),
        uv=uv,
        repeat=repeat,
    )
    theirs = {}
    for fast in (0, 1):
        if f"X_fast{fast}" in res:
            theirs[f"aniposelib {res['version']} triangulate(fast={bool(fast)})"] = (
                res[f"X_fast{fast}"],
                float(res[f"t_fast{fast}"]),
            )
            print(
                f"aniposelib triangulate(fast={bool(fast)}) first call (jit compile + run): "
                f"{1e3 * float(res[f't_first{fast}']):.0f} ms"
            )
    return theirs


def print_table(ours, theirs, Xt, N):
    rows = {**ours, **theirs}
    ref_name = "ours DLT+GN (refine_points)"
    ref_rms, _ = rms3(rows[ref_name][0], Xt)
    ref_t = rows[ref_name][1]
    print(
        f"\n{'method':44s} {'3D RMS mm':>10s} {'max mm':>8s} {'time ms':>9s} {'us/point':>9s} "
        f"{'RMS / ours':>10s} {'time / ours':>11s}"
    )
    for name, (Xm, t) in rows.items():
        r, mx = rms3(Xm, Xt)
        print(
            f"{name:44s} {r:10.4f} {mx:8.4f} {1e3 * t:9.2f} {1e6 * t / N:9.2f} "
            f"{r / ref_rms:10.3f} {t / ref_t:11.1f}"
        )
    a_names = [k for k in theirs]
    if a_names:
        Xa = theirs[a_names[0]][0]
        d = np.nanmax(np.linalg.norm(Xa - rows["ours DLT"][0], axis=1))
        print(
            f"\nmax |ours DLT - {a_names[0]}|: {d:.2e} mm (both linear DLT; GN moves to the ML "
            "point)"
        )


# ------------------------------------------------------------------ camera calibration

CHILD_CAL = textwrap.dedent(r"""
    import sys, time
    import numpy as np
    from aniposelib.cameras import Camera, CameraGroup
    d = np.load(sys.argv[1])

    def group():
        fields = zip(d["names"], d["size"], d["K"], d["rvec"], d["tvec"])
        return CameraGroup([Camera(name=str(n), size=tuple(int(v) for v in s), matrix=K,
                                   dist=np.zeros(5), rvec=rv, tvec=tv)
                            for n, s, K, rv, tv in fields])

    pts = d["uv"]  # (C, N, 2) distorted px, NaN unseen
    np.random.seed(int(d["seed"]))  # bundle_adjust_iter samples the points at random
    warm = group()  # compiles numba's code: a short call on a few points
    t = time.perf_counter()
    warm.bundle_adjust_iter(pts[:, :400], n_iters=1, max_nfev=2, verbose=False)
    t_warm = time.perf_counter() - t
    cg = group()
    t, c = time.perf_counter(), time.process_time()
    error = cg.bundle_adjust_iter(pts, verbose=False)
    dt, dc = time.perf_counter() - t, time.process_time() - c
    np.savez(sys.argv[2], t=dt, cpu=dc, t_warm=t_warm, error=error,
             K=np.stack([c.get_camera_matrix() for c in cg.cameras]),
             dist=np.stack([c.get_distortions() for c in cg.cameras]),
             rvec=np.stack([c.get_rotation() for c in cg.cameras]),
             tvec=np.stack([c.get_translation() for c in cg.cameras]))
""")


def _design_cameras(run):
    """The nominal cameras of RUN/design.toml: poses and lenses as designed, no distortion."""
    from prs_mocap.rig.design import load_run_design

    scene = load_run_design(run).scene
    return [nominal_camera(spec, scene) for spec in scene.cameras.camera]


def run_aniposelib_calibration(start, uv_tracks, seed=0):
    """aniposelib's bundle_adjust_iter from the cameras ``start`` on point tracks (C, N, 2)
    in the .venv-bench child: (its cameras as ours, (wall, CPU) seconds, its median
    error px, warm-up seconds)."""
    from scipy.spatial.transform import Rotation

    from prs_mocap.cameras.model import Camera

    r = run_child(
        CHILD_CAL,
        names=np.array([c.name for c in start]),
        size=np.array([[c.width, c.height] for c in start]),
        K=np.stack([c.K for c in start]),
        rvec=np.stack([Rotation.from_matrix(c.R).as_rotvec() for c in start]),
        tvec=np.stack([c.t for c in start]),
        uv=uv_tracks,
        seed=seed,
    )
    cams = [
        Camera(
            c.name,
            c.width,
            c.height,
            r["K"][i],
            r["dist"][i],
            Rotation.from_rotvec(r["rvec"][i]).as_matrix(),
            r["tvec"][i],
        )
        for i, c in enumerate(start)
    ]
    return cams, (float(r["t"]), float(r["cpu"])), float(r["error"]), float(r["t_warm"])


def wand_scaled(cams, uv, length_mm):
    """``cams`` scaled so that the median triangulated wand length is ``length_mm`` (a
    user's fix of a bundle's free scale); and that scale."""
    from prs_mocap.cameras.calibration.wand import transform_cameras, wand_lengths

    lengths = wand_lengths(cams, uv)
    s = length_mm / float(np.nanmedian(lengths))
    return transform_cameras(cams, np.eye(3), np.zeros(3), scale=s), s


def triangulate_true_views(cams, truth_dicts, X):
    """Points X (N, 3) mm imaged by the true cameras (exact rendered lens, noise-free)
    and triangulated with ``cams``: (N, 3) mm, NaN where fewer than two see them."""
    from prs_mocap.reports.evaluation import true_projection

    td = {d["name"]: d for d in truth_dicts}
    uv = np.full((len(cams), len(X), 2), np.nan)
    for i, c in enumerate(cams):
        u = true_projection(td[c.name], X)
        ok = np.all(np.isfinite(u), axis=1) & c.in_image(np.nan_to_num(u, nan=-1.0))
        uv[i, ok] = c.undistort_points(u[ok])
    Xe = refine_points(cams, uv, sigma=1.0, iterations=10).X
    Xe[np.isfinite(uv[..., 0]).sum(0) < 2] = np.nan
    return Xe


def similarity_to_truth(cams, truth_dicts, X):
    """``cams`` moved by the similarity (rotation, translation, scale; Umeyama) that best
    maps the points X (N, 3) mm, imaged by the true cameras and triangulated with
    ``cams``, onto X: the frame and scale both calibrations are compared in; and
    (scale, rotation deg, translation mm) of that map."""
    from prs_mocap.cameras.calibration.wand import transform_cameras
    from prs_mocap.common.geometry import umeyama

    Xe = triangulate_true_views(cams, truth_dicts, X)
    ok = np.all(np.isfinite(Xe), axis=1)
    s, R, t = umeyama(Xe[ok], X[ok])
    ang = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))
    return transform_cameras(cams, R, t, scale=s), (s, ang, float(np.linalg.norm(t)))


def wand_truth(run, captures):
    """(F, 2, 3) true wand marker centres (mm) of the wand captures, in capture order
    (evaluation only)."""
    import json

    out = []
    for cid in captures:
        m = json.loads((run / "truth" / "markers" / f"{cid}.json").read_text())["markers"]
        out.append([m[k] for k in sorted(m)])
    return np.array(out, float)


def wand_error_3d(cams, truth_dicts, X):
    """RMS (mm) of the wand markers X (N, 3) imaged by the true cameras (noise-free) and
    triangulated with ``cams`` against X: the cameras' error of the measured space,
    without the blobs' noise; and the number of markers."""
    Xe = triangulate_true_views(cams, truth_dicts, X)
    ok = np.all(np.isfinite(Xe), axis=1)
    return float(np.sqrt(np.mean(np.sum((Xe[ok] - X[ok]) ** 2, axis=1)))), int(ok.sum())


def accuracy(cams, truth, truth_dicts, X) -> dict:
    """Per camera the errors against truth (reports/evaluation.camera_errors) and the 3D
    wand error."""
    from prs_mocap.reports.evaluation import camera_errors

    ce = camera_errors(cams, truth, truth_dicts)
    per = {
        n: {
            "model_px": e["model_error_px"]["rms"],
            "pp_px": e["principal_point_error_px"],
            "centre_mm": e["centre_mm"],
            "rot_deg": e["rotation_deg"],
            "focal_pct": e["focal_pct"],
        }
        for n, e in ce.items()
    }
    wand_rms, n = wand_error_3d(cams, truth_dicts, X)
    return {"cameras": per, "wand_mm": wand_rms, "wand_markers": n}


_COLS = ("model_px", "pp_px", "centre_mm", "rot_deg", "focal_pct")


def print_accuracy(title: str, acc: dict) -> None:
    print(f"\n{title}")
    print(
        f"{'camera':<8} {'model px RMS':>12} {'pp px':>7} {'centre mm':>10} {'rot deg':>8} "
        f"{'focal %':>8}"
    )
    for n, e in acc["cameras"].items():
        print(
            f"{n:<8} {e['model_px']:>12.4f} {e['pp_px']:>7.3f} {e['centre_mm']:>10.3f} "
            f"{e['rot_deg']:>8.4f} {e['focal_pct']:>8.4f}"
        )
    vals = {k: np.array([e[k] for e in acc["cameras"].values()]) for k in _COLS}
    print(
        f"{'max':<8} {vals['model_px'].max():>12.4f} {vals['pp_px'].max():>7.3f} "
        f"{vals['centre_mm'].max():>10.3f} {vals['rot_deg'].max():>8.4f} "
        f"{vals['focal_pct'].max():>8.4f}"
    )
    print(
        f"3D wand error: {acc['wand_markers']} wand markers imaged by the true cameras "
        f"(noise-free) and triangulated with these: {acc['wand_mm']:.4f} mm RMS"
    )


def print_summary(rows: dict, times: dict) -> None:
    """One line per method: the accuracy maxima, the 3D wand error and the wall time."""
    ref = "ours"
    print(
        f"\n{'method':<34} {'model px':>9} {'pp px':>7} {'centre mm':>10} {'rot deg':>8} "
        f"{'focal %':>8} {'wand 3D mm':>11} {'time s':>7} {'time / aniposelib':>17}"
    )
    t_an = times["aniposelib 0.8.0 bundle_adjust_iter"]
    for name, acc in rows.items():
        v = {k: max(e[k] for e in acc["cameras"].values()) for k in _COLS}
        print(
            f"{name:<34} {v['model_px']:>9.4f} {v['pp_px']:>7.3f} {v['centre_mm']:>10.3f} "
            f"{v['rot_deg']:>8.4f} {v['focal_pct']:>8.4f} {acc['wand_mm']:>11.4f} "
            f"{times[name]:>7.2f} {times[name] / t_an:>17.2f}"
        )
    print(
        f"(camera columns: the worst camera; times: the best of the rounds; ratio ours / "
        f"aniposelib: {times[ref] / t_an:.2f})"
    )


def time_ours_calibration(inp):
    """Our calibration of the stage's observations and its covariance: (result, (wall,
    CPU) seconds)."""
    from prs_mocap.cameras.calibration.covariance import bundle_camera_covariance
    from prs_mocap.stages.calibrate_cameras import calibrate_inputs

    t, c = time.perf_counter(), time.process_time()
    cal = calibrate_inputs(inp)
    bundle_camera_covariance(cal.bundle)
    return cal, (time.perf_counter() - t, time.process_time() - c)


def calibration_mode(a) -> None:
    """See the module docstring, mode ``calibration``."""
    from pathlib import Path

    from prs_mocap.cameras.calibration.wand import label_frames
    from prs_mocap.cameras.model import load_cameras
    from prs_mocap.stages.calibrate_cameras import stage_inputs, wand_captures

    run = Path(a.run).resolve()
    if not wand_captures(run) or not (run / "truth" / "cameras.json").exists():
        print(f"{run}: no wand renders; making the run (prs-mocap run {a.scene})", flush=True)
        subprocess.run(
            [sys.executable, "-m", "prs_mocap.cli", "run", a.scene, "--out", str(run)],
            cwd=ROOT,
            check=True,
        )
    t = time.perf_counter()
    inp = stage_inputs(run, log=lambda m: None)
    t_obs = time.perf_counter() - t
    C, F = inp.uv.shape[:2]
    print(
        f"run {run}: {C} cameras, {F} wand frames; observations from the renders (blob "
        f"detection, not timed below: aniposelib gets them ready-made) {t_obs:.1f} s"
    )
    start = _design_cameras(run)
    uvl = label_frames(start, inp.uv)  # point tracks: both markers labelled across cameras
    tracks = uvl.reshape(C, 2 * F, 2)
    AN = "aniposelib 0.8.0 bundle_adjust_iter"
    runs, cpus = {"ours": [], AN: []}, {"ours": [], AN: []}
    for _ in range(a.repeat):  # alternating: the machine's load falls on both alike
        an, (t_an, c_an), err, t_warm = run_aniposelib_calibration(start, tracks)
        cal, (t_ours, c_ours) = time_ours_calibration(inp)
        runs[AN].append(t_an)
        runs["ours"].append(t_ours)
        cpus[AN].append(c_an)
        cpus["ours"].append(c_ours)
    times = {k: min(v) for k, v in runs.items()}
    print(
        f"aniposelib: median reprojection error {err:.4f} px; its warm-up call (numba "
        f"compilation) {t_warm:.1f} s, not counted"
    )
    for what, d in (("wall", runs), ("CPU (all threads)", cpus)):
        print(
            f"{what} times, s (alternating rounds): "
            + "; ".join(f"{k} " + ", ".join(f"{t:.2f}" for t in v) for k, v in d.items())
            + "; ratio ours / aniposelib per round "
            + ", ".join(f"{o / t:.2f}" for o, t in zip(d["ours"], d[AN]))
        )
    an, s_wand = wand_scaled(an, inp.uv, inp.length_mm)
    truth = load_cameras(run / "truth" / "cameras.json")
    truth_dicts = json_load(run / "truth" / "cameras.json")
    X = wand_truth(run, inp.captures).reshape(-1, 3)
    rows = {}
    for name, cams in (("ours", cal.cameras), ("aniposelib 0.8.0 bundle_adjust_iter", an)):
        aligned, (s, ang, dt) = similarity_to_truth(cams, truth_dicts, X)
        rows[name] = accuracy(aligned, truth, truth_dicts, X)
        scaled = f"; its wand-length scale {s_wand:.6f} before" if name != "ours" else ""
        print_accuracy(
            f"{name}: against RUN/truth after the similarity that best maps the wand markers "
            f"(true views, triangulated with these cameras) onto the true ones: scale "
            f"{s:.6f}, rotation {ang:.4f} deg, translation {dt:.3f} mm{scaled}",
            rows[name],
        )
    print_summary(rows, times)


def json_load(path):
    import json

    return json.loads(open(path).read())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mode", choices=("triangulation", "calibration"), default="triangulation")
    ap.add_argument(
        "--frames", type=int, default=200, help="noise draws of the marker set (default 200)"
    )
    ap.add_argument(
        "--noise", type=float, default=0.03, help="centroid noise sigma, px (default 0.03)"
    )
    ap.add_argument(
        "--repeat", type=int, help="timing repeats, best kept (default 3; 1 for calibration)"
    )
    ap.add_argument(
        "--run",
        default=os.path.join(ROOT, "runs", "default"),
        help="calibration: the finished run (default runs/default)",
    )
    ap.add_argument(
        "--scene",
        default=os.path.join(ROOT, "scenes", "vandriel2009.toml"),
        help="calibration: the scene of the run made when --run is missing",
    )
    ap.add_argument("--no-setup", action="store_true", help="do not create .venv-bench")
    a = ap.parse_args(argv)
    ensure_bench_venv(not a.no_setup)
    if a.mode == "calibration":
        a.repeat = a.repeat or 1
        calibration_mode(a)
        return
    a.repeat = a.repeat or 3
    cams, X, Xt, uv = observations(a.frames, a.noise)
    C, N = uv.shape[:2]
    print(
        f"{C} cameras (vandriel2009 nominal), {len(X)} markers x {a.frames} noise draws = "
        f"{N} points, noise {a.noise} px; seen in {np.isfinite(uv[..., 0]).sum(0).mean():.2f} "
        "views on average"
    )
    ours = time_ours(cams, uv, a.noise, a.repeat)
    theirs = time_aniposelib(cams, uv, a.repeat)
    print_table(ours, theirs, Xt, N)


if __name__ == "__main__":
    main()
