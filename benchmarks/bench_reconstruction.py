"""Throughput of the reconstruction: eight 659x493 images -> labelled 3D points,
in multi-camera frames per second, with the time per stage.

The same frames go through the current reconstruction package and, for a
before/after comparison in one run, through reconstruction/ as it was at a git
revision (default: BASELINE_REV, before detect_blobs_many and the vectorised
correspondence), materialised from `git show` into a temporary package. The whole
path is timed: sensor frame -> blobs (detect_blobs_many on the 8 images of a frame
where the package has it, else detect_blobs per image; full frames, no candidates)
-> undistort -> correspondence -> triangulation -> labelled points. Frames are
interleaved (baseline, current, baseline, ...) so that load drift on a shared
machine hits both alike; wall and process-CPU times are both reported (CPU time is
the fairer figure when other processes compete for the cores). The two outputs are
compared frame by frame (labels and 3D points), and each one's centroids
against the projections of the true marker centres (isolated blobs).

In the same run:
- the OpenCV floor: cv2.threshold + cv2.connectedComponentsWithStats on each
  659 x 493 sensor frame, single-threaded, interleaved image by image with
  detect_blobs (also single-threaded) on the same frames; printed as a ratio,
  together with detect_blobs on the sensor's simulated pixels only
  (candidates=, the path of the reconstruct stage);
- both cores: the current pipeline in --workers forked processes, each taking
  every K-th 8-camera frame (frames shared copy-on-write, results are the
  labelled points), frames/s over the wall time of the batch (a warm-up frame
  per worker excluded) and over the workers' CPU time (the rate on free cores);
- a moving stream (--stream N frames of 10 compact 3-marker bodies swaying at
  200 Hz, rendered and sensed frame by frame): the unlabelled path on every
  frame against prs_mocap.reconstruction.tracking.MarkerTracker, the same blobs for both,
  their labels compared frame by frame and both against the true centres; then
  the tracker in --workers processes, each on a contiguous part of the stream.

The matched tracks' own refined points start the weighted refinement
(match_points); the baseline triangulates from the DLT, as it did. One BLAS
thread per process, as `prs-mocap` runs (common/blas.py).

    .venv/bin/python benchmarks/bench_reconstruction.py [n_frames] [--baseline REV | --no-baseline]
        [--workers K] [--stream N]
"""

from __future__ import annotations

import argparse
import importlib
import multiprocessing
import os
import subprocess
import tempfile
import time

from prs_mocap.common.blas import pin_blas_threads

pin_blas_threads()  # as `prs-mocap` does: one BLAS thread per process, before numpy loads

import numpy as np  # noqa: E402

from prs_mocap.reconstruction.sensor import SensorModel, frame_rng  # noqa: E402
from prs_mocap.reconstruction.synthetic import (  # noqa: E402
    camera_ring,
    random_markers,
    render_markers,
)

from _common import BASELINE_REV, load_baseline  # noqa: E402

STAGES = ("blobs", "undistort", "correspondence", "triangulation", "labelling", "loop")
MODULES = ("camera", "blobs", "masks", "triangulation", "correspondence", "labelling")
# where each of the baseline's modules lives in the package today
CURRENT = {
    "camera": "prs_mocap.cameras.model",
    **{m: f"prs_mocap.reconstruction.{m}" for m in MODULES[1:]},
}


def current():
    return {m: importlib.import_module(CURRENT[m]) for m in MODULES}


def run_frame(mods, cams, images, templates, priors, wall, cpu):
    """One 8-camera frame through the whole path; adds each stage's wall and CPU
    time to wall / cpu, and the rest of the frame's time (the stage clocks, the
    result dict: the per-frame Python overhead of the loop) to "loop"."""
    detect = mods["blobs"].detect_blobs
    many = getattr(mods["blobs"], "detect_blobs_many", None)
    match = mods["correspondence"].match_views
    match_points = getattr(mods["correspondence"], "match_points", None)
    gather = mods["correspondence"]._gather
    refine = mods["triangulation"].refine_points
    label = mods["labelling"].label_points
    w0, c0 = sum(wall[k] for k in STAGES[:-1]), sum(cpu[k] for k in STAGES[:-1])

    def tick(stage, t, c):
        wall[stage] += time.perf_counter() - t
        cpu[stage] += time.process_time() - c
        return time.perf_counter(), time.process_time()

    ts, cs = time.perf_counter(), time.process_time()
    t, c = ts, cs
    bl = many(images) if many is not None else [detect(im) for im in images]
    t, c = tick("blobs", t, c)
    pts = [cam.undistort_points(b.xy) for cam, b in zip(cams, bl)]
    t, c = tick("undistort", t, c)
    if match_points is not None:  # the match's own refined points start the weighted refinement
        T, X0, _ = match_points(cams, pts)
    else:
        (T, _), X0 = match(cams, pts), None
    t, c = tick("correspondence", t, c)
    tri = refine(cams, gather(pts, T), X0=X0, sigma=0.03, iterations=4)
    t, c = tick("triangulation", t, c)
    res = label(tri.X, templates, priors)
    tick("labelling", t, c)
    out = {lb: tri.X[i] for lb, i in res.labels.items()}
    wall["loop"] += time.perf_counter() - ts - (sum(wall[k] for k in STAGES[:-1]) - w0)
    cpu["loop"] += time.process_time() - cs - (sum(cpu[k] for k in STAGES[:-1]) - c0)
    return out


def centroid_error(mods, cams, X, images):
    """RMS (px) of isolated blob centroids against the projected true centres
    (blobs within 1 px of exactly one projection, projections >= 15 px apart)."""
    err = []
    for cam, im in zip(cams, images):
        uv = cam.project(X)
        d = np.linalg.norm(uv[:, None] - uv[None], axis=-1) + np.eye(len(uv)) * 1e9
        iso = uv[d.min(1) > 15]
        b = mods["blobs"].detect_blobs(im)
        if len(b) and len(iso):
            e = np.linalg.norm(b.xy[None] - iso[:, None], axis=-1)
            k = e.argmin(1)
            ok = e[np.arange(len(iso)), k] < 1.0
            err += list(e[np.arange(len(iso)), k][ok])
    return float(np.sqrt(np.mean(np.square(err)))), len(err)


def floor_ratio(cams, frames, n, pix):
    """Per image ms of the OpenCV floor and of detect_blobs (full frame, and on
    the simulated pixels), single-threaded, interleaved on the same frames."""
    import cv2
    from prs_mocap.reconstruction.blobs import BlobConfig, detect_blobs

    thr = BlobConfig().threshold
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)

    def floor(im):
        _, b = cv2.threshold(im, thr, 255, cv2.THRESH_BINARY)
        return cv2.connectedComponentsWithStats(b.astype(np.uint8), connectivity=8)

    from prs_mocap.reconstruction.blobs import detect_blobs_many

    fns = {"floor": floor, "detect": detect_blobs}
    t = dict.fromkeys(list(fns) + ["detect (candidates)", "many"], 0.0)
    for f in range(n):
        for c in cams:
            im = frames[c.name][f]
            for k, fn in fns.items():
                c0 = time.process_time()
                fn(im)
                t[k] += time.process_time() - c0
            c0 = time.process_time()
            detect_blobs(im, candidates=pix[c.name])
            t["detect (candidates)"] += time.process_time() - c0
        c0 = time.process_time()
        detect_blobs_many([frames[c.name][f] for c in cams])
        t["many"] += time.process_time() - c0
    cv2.setNumThreads(threads)
    m = n * len(cams)
    r = {k: t[k] / t["floor"] for k in t}
    print(
        f"blob detection per 659x493 image, single-threaded CPU: OpenCV floor (threshold + "
        f"connectedComponentsWithStats) {1e3 * t['floor'] / m:.3f} ms; detect_blobs "
        f"{1e3 * t['detect'] / m:.3f} ms ({r['detect']:.2f}x the floor); detect_blobs_many on "
        f"the 8 images of a frame {1e3 * t['many'] / m:.3f} ms per image ({r['many']:.2f}x); "
        f"detect_blobs on the simulated pixels {1e3 * t['detect (candidates)'] / m:.3f} ms "
        f"({r['detect (candidates)']:.2f}x)"
    )


_SHARED: dict = {}  # the frames etc. of the parallel run, inherited by the forked workers


def _worker_frames(idx):
    import cv2

    cv2.setNumThreads(1)  # one core per worker: no cv2 thread pool competing with the other worker
    x = _SHARED
    c0 = time.process_time()
    out = []
    wall = dict.fromkeys(STAGES, 0.0)
    cpu = dict.fromkeys(STAGES, 0.0)
    for f in idx:
        out.append(
            len(
                run_frame(
                    x["mods"],
                    x["cams"],
                    [x["frames"][c.name][f] for c in x["cams"]],
                    x["templates"],
                    x["priors"],
                    wall,
                    cpu,
                )
            )
        )
    return out, time.process_time() - c0


def _pool_map(fn, warm_up, parts):
    """fn over parts, one part a forked process, after fn over warm_up in each process
    (imports, caches); returns (the results, wall seconds of the parts' map)."""
    ctx = multiprocessing.get_context("fork")
    with ctx.Pool(len(parts)) as pool:
        pool.map(fn, [warm_up] * len(parts), chunksize=1)
        t0 = time.perf_counter()
        res = pool.map(fn, parts, chunksize=1)
        return res, time.perf_counter() - t0


def parallel(workers, cams, frames, n, templates, priors):
    """Frames/s of the current pipeline over `workers` forked processes."""
    _SHARED.update(mods=current(), cams=cams, frames=frames, templates=templates, priors=priors)
    parts = [list(range(w, n, workers)) for w in range(workers)]
    res, wall = _pool_map(_worker_frames, [0], parts)
    cpu = sum(c for _o, c in res)
    print(
        f"{workers} worker processes (each every {workers}th 8-camera frame, cv2 single-threaded): "
        f"{n / wall:.1f} frames/s wall, {workers * n / cpu:.1f} frames/s on {workers} free cores "
        f"(CPU {1e3 * cpu / n:.2f} ms per frame); load average {os.getloadavg()[0]:.1f}"
    )


def stream_bodies(rng, n_bodies=10):
    """Rest pose (3 n_bodies, 3) mm of compact 3-marker bodies (marker clusters
    within 50 mm of their centre, markers >= 35 mm apart, centres >= 160 mm
    apart) and their templates / priors."""
    centres = random_markers(rng, n_bodies, min_sep_mm=160.0)
    X = np.concatenate(
        [
            c
            + random_markers(
                rng, 3, half_extent=(50.0, 50.0, 50.0), center=(0.0, 0.0, 0.0), min_sep_mm=35.0
            )
            for c in centres
        ]
    )
    templates = {f"b{i}": {f"b{i}.{j}": X[3 * i + j] for j in range(3)} for i in range(n_bodies)}
    return X, templates


def stream_frames(n):
    """The moving stream's cameras, templates, true path (n, 30, 3) mm, sensor frames
    and first-frame priors (where the bodies start: label_points' 50 mm gate)."""
    from prs_mocap.reconstruction.synthetic import moving_bodies

    cams = camera_ring()
    rng = np.random.default_rng(1)
    X0, templates = stream_bodies(rng)
    path = moving_bodies(rng, X0, [np.arange(3 * i, 3 * i + 3) for i in range(10)], n)
    sensor = SensorModel()
    frames = [
        [
            sensor.simulate(
                render_markers(c, path[f]), frame_rng(f, "stream", c.name), 1, floor=0.05
            )[0]
            for c in cams
        ]
        for f in range(n)
    ]
    priors = {f"b{i}.{j}": path[0][3 * i + j] for i in range(10) for j in range(3)}
    return cams, templates, path, frames, priors


def stream_compare(cams, templates, path, frames, priors):
    """The unlabelled path and MarkerTracker on every frame, interleaved, from the same
    blobs: CPU seconds of each, whether the labels agree, the largest point difference
    (mm), labels per frame and the errors against the true centres (mm)."""
    from prs_mocap.reconstruction.blobs import detect_blobs_many
    from prs_mocap.reconstruction.tracking import MarkerTracker, unlabelled_frame

    def blobs(images):
        return [c.undistort_points(b.xy) for c, b in zip(cams, detect_blobs_many(images))]

    def truth(f, lb):
        b, j = lb[1:].split(".")
        return path[f][3 * int(b) + int(j)]

    tracker = MarkerTracker(cams, templates, priors)
    last = dict(priors)
    r = {"t_full": 0.0, "t_track": 0.0, "same": True, "dmax": 0.0, "n_lab": []}
    r.update(e_full=[], e_track=[], tracker=tracker)
    for f in range(len(frames)):
        c0 = time.process_time()
        full, _ = unlabelled_frame(cams, blobs(frames[f]), templates, last)
        r["t_full"] += time.process_time() - c0
        last.update(full)  # the unlabelled path's priors: the last frame
        c0 = time.process_time()
        out = tracker.frame(blobs(frames[f]))
        r["t_track"] += time.process_time() - c0
        r["same"] &= out.labels.keys() == full.keys()
        r["dmax"] = max(
            [r["dmax"]]
            + [float(np.abs(out.labels[lb] - full[lb]).max()) for lb in full if lb in out.labels]
        )
        r["n_lab"].append(len(out.labels))
        r["e_full"] += [np.linalg.norm(x - truth(f, lb)) for lb, x in full.items()]
        r["e_track"] += [np.linalg.norm(x - truth(f, lb)) for lb, x in out.labels.items()]
    return r


def print_stream(n, workers, path, r):
    t_full, t_track = r["t_full"], r["t_track"]
    step = np.linalg.norm(np.diff(path, axis=0), axis=2).max()
    print(
        f"moving stream: {n} frames at 200 Hz, 10 bodies of 3 markers (up to "
        f"{step:.1f} mm per frame), {np.mean(r['n_lab']):.1f} / 30 labelled"
    )
    print(
        f"  unlabelled path every frame: {1e3 * t_full / n:.2f} ms CPU per 8-camera frame "
        f"({1000 * workers * n / (1e3 * t_full):.0f} frames/s on {workers} free cores)"
    )
    print(
        f"  MarkerTracker: {1e3 * t_track / n:.2f} ms CPU per frame "
        f"({1000 * workers * n / (1e3 * t_track):.0f} frames/s on {workers} free cores), "
        f"{r['tracker'].booted} of {n} frames through the unlabelled path"
    )
    e_full, e_track = r["e_full"], r["e_track"]
    print(
        f"  same labels as the unlabelled path in every frame: {r['same']}; max |dX| "
        f"{r['dmax']:.2e} mm (other views where blobs merge); against the true marker "
        f"centres, RMS: unlabelled path {np.sqrt(np.mean(np.square(e_full))):.4f} mm "
        f"({len(e_full)} points), tracker {np.sqrt(np.mean(np.square(e_track))):.4f} mm "
        f"({len(e_track)})"
    )


def stream_parallel(n, workers, cams, templates, path, frames):
    """The tracker over `workers` forked processes, each on a contiguous part."""
    _SHARED.update(stream=(cams, templates, path, frames))
    parts = [range(w * n // workers, (w + 1) * n // workers) for w in range(workers)]
    res, wall = _pool_map(_stream_worker, range(0, 2), parts)
    cpu = sum(c for c, _b in res)
    print(
        f"  MarkerTracker in {workers} worker processes (cv2 single-threaded): "
        f"{n / wall:.1f} frames/s wall, {workers * n / cpu:.1f} frames/s on {workers} free "
        f"cores (CPU {1e3 * cpu / n:.2f} ms per frame), {sum(b for _c, b in res)} unlabelled "
        f"frames; load average {os.getloadavg()[0]:.1f}"
    )


def stream(n, workers):
    """A moving stream (rigid bodies swaying at 200 Hz, synthetic/moving_bodies):
    the unlabelled path on every frame against MarkerTracker, interleaved frame
    by frame, both from the same blobs; the labels and points compared; then the
    tracker over `workers` forked processes, each on a contiguous part of the
    stream (a tracker needs consecutive frames; each part starts unlabelled)."""
    import cv2

    threads = cv2.getNumThreads()
    # both paths single-threaded; and a pool forked while cv2's threads run can deadlock
    cv2.setNumThreads(1)
    cams, templates, path, frames, priors = stream_frames(n)
    print_stream(n, workers, path, stream_compare(cams, templates, path, frames, priors))
    if workers > 1:
        stream_parallel(n, workers, cams, templates, path, frames)
    cv2.setNumThreads(threads)


def _stream_worker(frames_idx):
    import cv2

    cv2.setNumThreads(1)
    from prs_mocap.reconstruction.blobs import detect_blobs_many
    from prs_mocap.reconstruction.tracking import MarkerTracker

    cams, templates, path, frames = _SHARED["stream"]
    f0 = frames_idx[0]  # each part's priors: where the bodies are at its start
    tr = MarkerTracker(
        cams, templates, {f"b{i}.{j}": path[f0][3 * i + j] for i in range(10) for j in range(3)}
    )
    c0 = time.process_time()
    for f in frames_idx:
        tr.frame([c.undistort_points(b.xy) for c, b in zip(cams, detect_blobs_many(frames[f]))])
    return time.process_time() - c0, tr.booted


def report(name, n, wall, cpu):
    tw, tc = sum(wall.values()), sum(cpu.values())
    print(
        f"{name}: {n / tw:7.1f} frames/s wall, {n / tc:7.1f} frames/s CPU "
        f"({1e3 * tw / n:.2f} ms / {1e3 * tc / n:.2f} ms per 8-camera frame)"
    )
    for k in STAGES:
        print(
            f"  {k:15s} {1e3 * wall[k] / n:8.2f} ms wall {1e3 * cpu[k] / n:8.2f} ms CPU  "
            f"({100 * wall[k] / tw:4.1f} %)"
        )
    return tw, tc


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("n", nargs="?", type=int, default=20, help="multi-camera frames (default 20)")
    ap.add_argument(
        "--baseline",
        default=BASELINE_REV,
        help=f"git revision to compare with (default {BASELINE_REV})",
    )
    ap.add_argument("--no-baseline", action="store_true", help="time the current package only")
    ap.add_argument(
        "--workers", type=int, default=2, help="processes of the parallel run (default 2; 0: none)"
    )
    ap.add_argument(
        "--stream",
        type=int,
        default=200,
        metavar="N",
        help="frames of the moving stream for MarkerTracker (default 200; 0: none)",
    )
    return ap.parse_args(argv)


def synthetic_frames(n):
    """The ring's cameras, 30 markers (10 bodies of 3), their templates and priors, n
    sensor frames per camera, the simulated pixels, and the simulation's wall and CPU
    seconds per 8-camera frame."""
    cams = camera_ring()
    rng = np.random.default_rng(0)
    X = random_markers(rng, 30)
    templates = {f"b{i}": {f"b{i}.{j}": X[3 * i + j] for j in range(3)} for i in range(10)}
    priors = {lb: p for t in templates.values() for lb, p in t.items()}
    sensor = SensorModel()
    t0 = time.perf_counter()
    rad = {c.name: render_markers(c, X) for c in cams}
    c0 = time.process_time()
    frames = {
        c.name: sensor.simulate(rad[c.name], frame_rng(0, "bench", c.name), n, floor=0.05)
        for c in cams
    }
    t_sim = (time.perf_counter() - t0) / n
    c_sim = (time.process_time() - c0) / n
    pix = {c.name: sensor.simulated_pixels(rad[c.name], 0.05) for c in cams}
    return cams, X, templates, priors, frames, pix, (t_sim, c_sim)


def packages(a):
    """{name: modules}: the baseline (unless --no-baseline or git fails) and the current."""
    runs = {"current": current()}
    if not a.no_baseline:
        tmp = tempfile.mkdtemp(prefix="bench_recon_")
        try:
            base = load_baseline(a.baseline, tmp, "reconstruction", MODULES)
            runs = {f"baseline {a.baseline}": base, **runs}
        except (subprocess.CalledProcessError, FileNotFoundError) as exc:
            print(f"(no baseline: git show {a.baseline} failed: {exc})")
    return runs


def time_packages(runs, cams, frames, n, templates, priors):
    """Every frame through each package, interleaved; (wall, cpu, labelled points)."""
    wall = {k: dict.fromkeys(STAGES, 0.0) for k in runs}
    cpu = {k: dict.fromkeys(STAGES, 0.0) for k in runs}
    out = {k: [] for k in runs}
    for k, mods in runs.items():  # warm-up (imports, caches)
        run_frame(
            mods,
            cams,
            [frames[c.name][0] for c in cams],
            templates,
            priors,
            dict.fromkeys(STAGES, 0.0),
            dict.fromkeys(STAGES, 0.0),
        )
    for f in range(n):
        images = [frames[c.name][f] for c in cams]
        for k, mods in runs.items():
            out[k].append(run_frame(mods, cams, images, templates, priors, wall[k], cpu[k]))
    return wall, cpu, out


def compare_baseline(runs, out, tot, cpu):
    """The baseline's labels and points against the current's, and the speed-ups."""
    cur = out["current"]
    base = next(k for k in runs if k != "current")
    same = all(o1.keys() == o2.keys() for o1, o2 in zip(out[base], cur))
    dmax = max(
        (np.abs(o1[lb] - o2[lb]).max() for o1, o2 in zip(out[base], cur) for lb in o1 if lb in o2),
        default=0.0,
    )
    print(f"same labels as the baseline in every frame: {same}; max |dX| {dmax:.2e} mm")
    tw0, tc0 = tot[base]
    tw1, tc1 = tot["current"]
    print(
        f"speed-up: {tw0 / tw1:.1f}x wall, {tc0 / tc1:.1f}x CPU; per stage (CPU): "
        + ", ".join(f"{k} {cpu[base][k] / max(cpu['current'][k], 1e-12):.1f}x" for k in STAGES)
    )


def main(argv=None):
    a = parse_args(argv)
    n = a.n
    cams, X, templates, priors, frames, pix, (t_sim, c_sim) = synthetic_frames(n)
    runs = packages(a)
    wall, cpu, out = time_packages(runs, cams, frames, n, templates, priors)
    print(
        f"frames: {n}, markers: 30, cameras: 8 (659x493), load average "
        f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    tot = {k: report(k, n, wall[k], cpu[k]) for k in runs}
    print(f"labelled points per frame: {np.mean([len(o) for o in out['current']]):.1f} / 30")
    if len(runs) == 2:
        compare_baseline(runs, out, tot, cpu)
    for k, mods in runs.items():
        e, m = centroid_error(mods, cams, X, [frames[c.name][0] for c in cams])
        print(
            f"{k}: centroid error vs the projected true centres {e:.4f} px RMS over {m} "
            "isolated blobs (frame 0)"
        )
    floor_ratio(cams, frames, min(n, 10), pix)
    if a.workers > 1:
        parallel(a.workers, cams, frames, n, templates, priors)
    if a.stream:
        stream(a.stream, max(a.workers, 1))
    print(
        f"(sensor simulation, not part of the camera pipeline: {1e3 * t_sim:.1f} ms wall, "
        f"{1e3 * c_sim:.1f} ms CPU per 8-camera frame)"
    )


if __name__ == "__main__":
    main()
