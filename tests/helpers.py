"""Helpers the test files share (import them from here, not from conftest or from
another test file): the command line as a user runs it, run-directory clones,
Blender render jobs in both runtimes, synthetic disc images, and a tiny
independent blob finder that checks renders (the real detector lives in
reconstruction/; this one only checks Blender's output).

The repository root is on sys.path (pytest's rootdir, or PYTHONPATH), so
``tests.helpers``, ``blender.<module>`` and ``benchmarks.<module>`` import as
packages and no test edits sys.path; a blender/ module that imports its
siblings as Blender does (top-level) comes from :func:`blender_module`.
"""
from __future__ import annotations

import importlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import OpenEXR

ROOT = Path(__file__).resolve().parent.parent
# the masking capture, the lowest and highest Phase I poses and one tilted Phase II pose
CHAIN_CAPTURES = "mask,phase1.1,phase1.5,phase2.1.1"

# ------------------------------------------------------------------ the command line


def prs_mocap(*args: str, check: bool = True, **kw) -> subprocess.CompletedProcess:
    """Run the command line as a user would (same interpreter, repo root as cwd)."""
    return subprocess.run([sys.executable, "-m", "prs_mocap.cli", *args], cwd=ROOT, capture_output=True,
                          text=True, check=check, **kw)


def clone_run(src: Path, dst: Path, design_edit: dict | None = None) -> Path:
    """A second RUN sharing src's renders (symlink) with copies of its scene, design, plan,
    truth and jobs; ``design_edit`` ({section: {key: value}}) changes keys of design.toml,
    what the analysis side reads."""
    import tomllib

    from prs_mocap.rig.design import dump_toml
    dst.mkdir(parents=True)
    os.symlink((src / "renders").resolve(), dst / "renders")
    for name in ("truth", "jobs", "cameras"):
        if (src / name).exists():
            shutil.copytree(src / name, dst / name)
    for name in ("scene.toml", "plan.json"):
        shutil.copy(src / name, dst / name)
    design = tomllib.loads((src / "design.toml").read_text())
    for sec, kv in (design_edit or {}).items():
        design[sec].update(kv)
    (dst / "design.toml").write_text(dump_toml(design))
    return dst


# ------------------------------------------------------------------ Blender render jobs

SCRIPT = os.path.join(ROOT, "blender", "render_job.py")
TINY = os.path.join(ROOT, "tests", "data", "tiny_job.json")
BLENDER = os.environ.get("PRS_BLENDER", shutil.which("blender") or "/usr/bin/blender")
RUNTIMES = ["bpy", "blender"]


def command(runtime, job_path):
    if runtime == "bpy":
        return [sys.executable, SCRIPT, job_path]
    return [BLENDER, "-b", "--factory-startup", "--python-exit-code", "1", "--python", SCRIPT, "--", job_path]


def run_job(runtime, job, workdir, name="job.json", check=True):
    os.makedirs(workdir, exist_ok=True)
    path = os.path.join(workdir, name)
    with open(path, "w") as f:
        json.dump(job, f)
    p = subprocess.run(command(runtime, path), capture_output=True, text=True, timeout=900)
    if check and p.returncode != 0:
        raise AssertionError("%s failed (%d):\n%s\n%s" % (runtime, p.returncode, p.stdout[-3000:], p.stderr[-3000:]))
    return p


def tiny_job(run_dir, **over):
    with open(TINY) as f:
        job = json.load(f)
    job["run_dir"] = str(run_dir)
    job.update(over)
    return job


def grid_job(run_dir):
    """Markers-only: cam1 2 m from a grid of markers that fills its image; cam2 faces cam1."""
    markers = []
    k = 0
    for i, x in enumerate(np.linspace(-500.0, 500.0, 11)):
        for j, z in enumerate(np.linspace(-360.0, 360.0, 9)):
            if i == 5 and j == 4:
                continue                            # leave the centre free: cam2's ring shows there
            y = (-300.0, 0.0, 400.0)[(i + j) % 3]   # depth 1.7, 2.0, 2.4 m
            s = (2000.0 + y) / 2000.0               # keep the grid filling the view at every depth
            k += 1
            markers.append({"label": "grid.%d" % k, "body": "grid",
                            "position_mm": [x * s, y, z * s], "normal": [0.0, -1.0, 0.0]})
    eye = [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]
    cams = [
        {"name": "cam1", "lens_mm": 12.0, "sensor_width_mm": 6.5241, "shift_x": 0.0, "shift_y": 0.0,
         "position_mm": [0.0, -2000.0, 0.0], "rotation": [[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]],
         "strobe": {"radius_mm": 40.0, "strength": 1.0}},
        {"name": "cam2", "lens_mm": 12.0, "sensor_width_mm": 6.5241, "shift_x": 0.0, "shift_y": 0.0,
         "position_mm": [0.0, 3000.0, 0.0], "rotation": [[-1.0, 0, 0], [0, 0, 1.0], [0, 1.0, 0]],
         "strobe": {"radius_mm": 40.0, "strength": 1.0}},
    ]
    # no "samples": the job default (blender/job.py DEFAULT_SAMPLES) is what is tested here
    return {"version": 1, "run_dir": str(run_dir), "seed": 7, "resolution": [659, 493],
            "blend_file": None, "write_truth": True, "markers_only": True, "glints": True,
            "marker": {"diameter_mm": 14.0, "stem_length_mm": 8.0, "stem_diameter_mm": 3.0},
            "bodies": [{"name": "grid", "parent": None, "shapes": []}],
            "markers": markers, "cameras": cams,
            "captures": [{"id": "grid", "frame": 1, "cameras": ["cam1"], "bodies": {"grid": eye}}]}


def images(run_dir):
    """{(capture, camera): image} of every render below run_dir."""
    renders = os.path.join(run_dir, "renders")
    return {(cap, fn[:-4]): read_exr(os.path.join(renders, cap, fn))
            for cap in sorted(os.listdir(renders)) for fn in sorted(os.listdir(os.path.join(renders, cap)))}


def blender_module(name: str):
    """blender/<name>.py imported as Blender runs it: its siblings (cameras, exrmeta,
    ...) are top-level modules there, so blender/ goes on sys.path, appended (it
    never shadows a project module).  The one place the tests touch sys.path."""
    d = os.path.join(ROOT, "blender")
    if d not in sys.path:
        sys.path.append(d)
    return importlib.import_module(name)


# ------------------------------------------------------------------ synthetic images

def disc_image(centres, r=4.2, peak=0.7, W=659, H=493):
    """Radiance image (H, W) of anti-aliased discs of radius r px at pixel centres."""
    from prs_mocap.cameras.model import Camera
    from prs_mocap.reconstruction.synthetic import render_markers
    cam = Camera("c", W, H, [[1000, 0, 0], [0, 1000, 0], [0, 0, 1]])
    # extra_discs draws in pixels directly
    return render_markers(cam, np.zeros((0, 3)), extra_discs=[(x, y, r, peak) for x, y in centres])


# ------------------------------------------------------------------ render checks (independent blob finder)


def read_exr(path):
    """Float64 HxW image: mean of R, G, B (or the Y channel)."""
    with OpenEXR.File(str(path)) as f:
        ch = f.channels()
        if "RGB" in ch:
            px = np.asarray(ch["RGB"].pixels, dtype=np.float64)
            return px.mean(axis=2)
        if all(k in ch for k in "RGB"):
            return np.mean([np.asarray(ch[k].pixels, dtype=np.float64) for k in "RGB"], axis=0)
        if "Y" in ch:
            return np.asarray(ch["Y"].pixels, dtype=np.float64)
        raise ValueError("%s: no RGB or Y channels (%s)" % (path, list(ch)))


def blobs(img, threshold=0.02):
    """Intensity-weighted centroids of 8-connected components above threshold.

    Returns an array of rows (x, y, area_px, peak, equivalent_diameter_px)."""
    mask = (img > threshold).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    out = []
    for k in range(1, n):
        x0, y0, w, h, area = stats[k]
        sub = lab[y0:y0 + h, x0:x0 + w] == k
        wgt = np.where(sub, img[y0:y0 + h, x0:x0 + w] - threshold, 0.0)
        s = wgt.sum()
        ys, xs = np.mgrid[y0:y0 + h, x0:x0 + w]
        out.append(((wgt * xs).sum() / s, (wgt * ys).sum() / s, area,
                    img[y0:y0 + h, x0:x0 + w][sub].max(), 2.0 * np.sqrt(area / np.pi)))
    return np.array(out).reshape(-1, 5)


def load_cameras(path):
    with open(path) as f:
        return {c["name"]: c for c in json.load(f)}


def project(cam, X):
    """The exact rendered projection of a truth camera dict: its "lens" polynomial
    (cameras/lens.py) when it has one, else the OpenCV pinhole pixel = K (R X + t)
    (no distortion). X: (n, 3) mm. Returns (pixels (n, 2), depths (n,))."""
    X = np.atleast_2d(np.asarray(X, dtype=np.float64))
    Xc = X @ np.asarray(cam["R"]).T + np.asarray(cam["t"])
    lens = cam.get("lens") or {}
    if lens.get("model") == "fisheye_lens_polynomial":
        from prs_mocap.cameras.lens import PolynomialLens
        cx, cy = lens["principal_point_px"]
        uv = PolynomialLens(np.asarray(lens["polynomial"], float), lens["pixel_mm"], cx, cy).project_camera(Xc)
        return uv, Xc[:, 2]
    uvw = Xc @ np.asarray(cam["K"]).T
    return uvw[:, :2] / uvw[:, 2:3], Xc[:, 2]


def match_markers(img, cam, markers, threshold=0.02, isolation=3.0, max_dist=2.0,
                  marker_diameter_mm=None, min_area_frac=0.0):
    """Match truth markers {label: xyz} to blobs; keep isolated ones.

    Returns (errors: {label: (dx, dy)}, blob table). A marker counts when its
    nearest blob is within max_dist px and no other blob is within `isolation`
    blob diameters of it. With marker_diameter_mm and min_area_frac > 0, blobs
    smaller than min_area_frac of the expected disc (partly occluded markers)
    are left out too."""
    b = blobs(img, threshold)
    labels = sorted(markers)
    uv, z = project(cam, [markers[k] for k in labels])
    W, H = cam["width"], cam["height"]
    errs = {}
    for k, (lab, p, depth) in enumerate(zip(labels, uv, z)):
        if depth <= 0 or not (5 <= p[0] <= W - 6 and 5 <= p[1] <= H - 6) or len(b) == 0:
            continue
        d = np.hypot(b[:, 0] - p[0], b[:, 1] - p[1])
        i = int(np.argmin(d))
        if d[i] > max_dist:
            continue
        near = np.hypot(uv[:, 0] - p[0], uv[:, 1] - p[1])
        near[k] = np.inf
        # another marker projects close by (overlap): within `isolation` diameters of
        # this marker's blob or disc (not the median blob, which small glints pull down)
        size = max(b[i, 4], cam["K"][0][0] * marker_diameter_mm / depth if marker_diameter_mm else 0.0)
        if near.min() < isolation * size:
            continue
        others = np.delete(b, i, axis=0)
        if len(others):
            sep = np.hypot(others[:, 0] - b[i, 0], others[:, 1] - b[i, 1])
            if sep.min() < isolation * b[i, 4] + others[np.argmin(sep), 4] / 2:
                continue
        if min_area_frac > 0 and marker_diameter_mm:
            f = cam["K"][0][0]
            expected = np.pi * (0.5 * f * marker_diameter_mm / depth) ** 2
            if b[i, 2] < min_area_frac * expected:
                continue
        errs[lab] = (b[i, 0] - p[0], b[i, 1] - p[1])
    return errs, b


def assert_planner_predicts_the_views_kept(run: Path) -> None:
    """The planner's visibility model (planning/marker_precision.py, with the reconstruction's
    hidden-view rule on the design's bodies) against the views the reconstruction kept:
    mean cameras per model marker (prs_mocap.calibration.ml.MODEL_BODIES) in the calibration
    captures within 20 %.  On six rendered runs (default scene seeds 2009, 11, 12, 13;
    planned vandriel2009 and as_built) it predicts 6-18 % more than the reconstruction
    keeps (which also drops views by flux and by their disagreement), 9-10 % on the two
    test chains; without the hidden views 7.2-7.5, 43-64 % more.  Prediction:
    RUN/results/prediction.json (reports/plan_section.py); kept: RUN/reconstruction."""
    from prs_mocap.calibration.ml import MODEL_BODIES
    from prs_mocap.calibration.observations import body_of, load_reconstruction
    from prs_mocap.reports.plan_section import prediction
    from prs_mocap.rig.design import load_run_design

    pred = prediction(run)["marker_precision"]["mean_views"]          # computed and kept when absent
    cal = [c.id for c in load_run_design(run).captures if c.kind != "validation"]
    obs = load_reconstruction([run / "reconstruction" / f"{c}.json" for c in cal])
    kept = float(np.mean([len(v[0]) for rec in obs.views.values() for lab, v in rec.items()
                          if body_of(lab) in MODEL_BODIES]))
    print(f"views per model marker: predicted {pred:.2f}, kept {kept:.2f}")
    assert abs(pred - kept) < 0.2 * kept, (pred, kept)


# ------------------------------------------------------------------ Dask processes

DASK = Path(sys.executable).parent / "dask"  # this environment's `dask` command


def free_port() -> int:
    """A TCP port of 127.0.0.1 that nothing listens on now."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class DaskProcesses:
    """`dask scheduler` and `dask worker` processes on 127.0.0.1 as a user starts them,
    each in its own process group (a worker's nanny, its worker process and the
    renderers the worker starts share one), logs in ``logs``.  :meth:`stop` ends every
    group that is left, SIGTERM first and SIGKILL after ``grace`` seconds; use it as a
    context manager so that a failing test stops them too."""

    def __init__(self, logs: Path, grace: float = 10.0):
        self.logs, self.grace = Path(logs), grace
        self.logs.mkdir(parents=True, exist_ok=True)
        self.procs: dict[str, subprocess.Popen] = {}

    def __enter__(self) -> DaskProcesses:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _start(self, name: str, argv: list[str], cwd: Path | None = None,
               env: dict | None = None) -> subprocess.Popen:
        log = open(self.logs / f"{name}.log", "w")
        p = subprocess.Popen(argv, cwd=cwd or self.logs, env=env, stdout=log,
                             stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             start_new_session=True)
        log.close()
        self.procs[name] = p
        return p

    def scheduler(self, name: str = "scheduler", timeout: float = 120.0) -> str:
        """Start a scheduler on free ports; its address once it accepts connections."""
        import socket
        import time

        port, dash = free_port(), free_port()
        p = self._start(name, [str(DASK), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--dashboard-address", f"127.0.0.1:{dash}"])
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            assert p.poll() is None, (self.logs / f"{name}.log").read_text()[-2000:]
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                return f"tcp://127.0.0.1:{port}"
            except OSError:
                time.sleep(0.2)
        raise TimeoutError(f"dask scheduler {name} not up after {timeout} s")

    def worker(self, address: str, name: str, nthreads: int = 1, python: str | None = None,
               prefix: tuple[str, ...] = (), env: dict | None = None) -> subprocess.Popen:
        """Start `dask worker ADDRESS --nthreads N --name NAME` (with ``python -m dask`` of
        another interpreter if given, behind ``prefix``, e.g. an unshare command)."""
        cmd = [python, "-m", "dask"] if python else [str(DASK)]
        local = self.logs / f"{name}-space"
        return self._start(name, [*prefix, *cmd, "worker", address, "--nthreads", str(nthreads),
                                  "--name", name, "--host", "127.0.0.1", "--no-dashboard",
                                  "--local-directory", str(local)], env=env)

    def kill(self, name: str, sig: int = 9) -> None:
        """Signal the whole process group of ``name`` (SIGKILL: a machine gone) and reap it."""
        import signal

        p = self.procs.pop(name)
        try:
            os.killpg(p.pid, sig)
        except ProcessLookupError:
            pass
        try:
            p.wait(timeout=self.grace)
        except subprocess.TimeoutExpired:
            pass
        try:  # what is left of the group (a renderer the leader did not stop)
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        p.wait()

    def stop(self) -> None:
        import signal

        for name in reversed(list(self.procs)):
            self.kill(name, signal.SIGTERM)
