"""Our triangulation side by side with aniposelib's CameraGroup.triangulate.

Same 2D observations for both: the default scene's eight cameras
(prs_mocap.lab.jobs.nominal_camera for every camera of scenes/vandriel2009.toml),
the scene's marker set at capture phase1.3 (24 markers), projected into every
camera with Gaussian centroid noise (default 0.03 px, the per-frame centroid
noise of the default sensor), for n_frames independent noise draws.

aniposelib 0.8.0 pulls opencv-contrib-python, numba, jax and pandas, which
clash with opencv-python-headless in the main venv, so it lives in its own
venv (.venv-bench, created on first use unless --no-setup) and runs in a
subprocess; observations go there and 3D points and timings come back via .npz.
Timings are measured inside each process (best of --repeat runs after a
warm-up call on the same data), so subprocess start-up and jax compilation are
not counted (the first call, with compilation, is printed separately).

Prints per method the 3D RMS and max error against the true marker centres (mm), the
time (ms, us per point) and both relative to ours (DLT + Gauss-Newton).

    .venv/bin/python benchmarks/bench_aniposelib.py [--frames 200] [--noise 0.03] [--repeat 3]
        [--no-setup]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import textwrap
import time

import numpy as np

from prs_mocap.lab.jobs import Lab, nominal_camera
from prs_mocap.reconstruction.triangulation import refine_points, triangulate_dlt
from prs_mocap.rig.scene import load_scene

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


def time_aniposelib(cams, uv, repeat):
    """{method: (points, best seconds)} of aniposelib in the .venv-bench child; prints the
    first call's time (jax compilation included)."""
    from scipy.spatial.transform import Rotation

    with tempfile.TemporaryDirectory(prefix="bench_anipose_") as tmp:
        fin, fout = os.path.join(tmp, "in.npz"), os.path.join(tmp, "out.npz")
        np.savez(
            fin,
            names=np.array([c.name for c in cams]),
            size=np.array([[c.width, c.height] for c in cams]),
            K=np.stack([c.K for c in cams]),
            dist=np.stack([c.dist for c in cams]),
            rvec=np.stack([Rotation.from_matrix(c.R).as_rotvec() for c in cams]),
            tvec=np.stack([c.t for c in cams]),
            uv=uv,
            repeat=repeat,
        )
        script = os.path.join(tmp, "child.py")
        with open(script, "w") as fh:
            fh.write(CHILD)
        env = dict(os.environ, PYTHONWARNINGS="ignore")
        subprocess.run([BENCH_PY, script, fin, fout], check=True, env=env, cwd=tmp)
        res = dict(np.load(fout))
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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--frames", type=int, default=200, help="noise draws of the marker set (default 200)"
    )
    ap.add_argument(
        "--noise", type=float, default=0.03, help="centroid noise sigma, px (default 0.03)"
    )
    ap.add_argument("--repeat", type=int, default=3, help="timing repeats, best kept (default 3)")
    ap.add_argument("--no-setup", action="store_true", help="do not create .venv-bench")
    a = ap.parse_args(argv)
    ensure_bench_venv(not a.no_setup)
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
