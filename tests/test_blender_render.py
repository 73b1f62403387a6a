"""blender/render_job.py end to end, in both runtimes (bpy 5.0 module and Blender 3.4).

Renders the hand-made job tests/data/tiny_job.json (5 bodies, 9 markers, 2
cameras, 2 captures) and a generated markers-only grid spanning the whole
image (off-axis markers, varying depth, another camera's strobe ring in view);
checks blob centroids against the projection of the exported truth, truth file
conventions, resumability (byte-identical re-render), and error handling.
"""

import copy
import hashlib
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from tests import helpers as bh
from tests.helpers import BLENDER, RUNTIMES, TINY, command, run_job, tiny_job

from prs_mocap.lab import render_check as rc
from prs_mocap.lab.render_check import grid_job

RMS_PX, MAX_PX = 0.05, 0.15


def centroid_errors(run_dir):
    cams = rc.load_truth_cameras(os.path.join(run_dir, "truth", "cameras.json"))
    errs, per_image = [], {}
    renders = os.path.join(run_dir, "renders")
    for cap in sorted(os.listdir(renders)):
        with open(os.path.join(run_dir, "truth", "markers", cap + ".json")) as f:
            mk = json.load(f)["markers"]
        for fn in sorted(os.listdir(os.path.join(renders, cap))):
            cam = fn[:-4]
            img = rc.read_exr(os.path.join(renders, cap, fn))
            assert img.shape == (493, 659)
            e, b = rc.match_markers(img, cams[cam], mk)
            per_image[(cap, cam)] = (e, b)
            errs.extend(e.values())
    e = np.array(errs).reshape(-1, 2)
    r = np.hypot(e[:, 0], e[:, 1])
    return r, per_image


def sha(path):
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def tree_hashes(run_dir):
    out = {}
    for dp, _, fns in os.walk(os.path.join(run_dir, "renders")):
        for fn in fns:
            out[os.path.relpath(os.path.join(dp, fn), run_dir)] = sha(os.path.join(dp, fn))
    return out


@pytest.fixture(scope="module", params=RUNTIMES)
def tiny_run(request, tmp_path_factory):
    runtime = request.param
    base = tmp_path_factory.mktemp("tiny_" + runtime)
    run_dir = base / "RUN"
    # pre-existing poses.json entry of another capture must survive the merge
    (run_dir / "truth").mkdir(parents=True)
    (run_dir / "truth" / "poses.json").write_text(json.dumps({"other.1": {"x": [[1.0]]}}))
    job = tiny_job(run_dir, blend_file="scene.blend")
    p = run_job(runtime, job, str(base))
    return runtime, str(base), str(run_dir), job, p


@pytest.fixture(scope="module", params=RUNTIMES)
def grid_run(request, tmp_path_factory):
    runtime = request.param
    base = tmp_path_factory.mktemp("grid_" + runtime)
    job = grid_job(base / "RUN")
    run_job(runtime, job, str(base))
    return runtime, str(base / "RUN"), job


@pytest.mark.render
def test_tiny_outputs_and_progress(tiny_run):
    runtime, _, run_dir, job, p = tiny_run
    for cap in job["captures"]:
        for cam in cap["cameras"]:
            assert os.path.isfile(os.path.join(run_dir, "renders", cap["id"], cam + ".exr"))
    assert "[1/4] phase1.1/cam1" in p.stdout and "[4/4] phase1.2/cam2" in p.stdout
    assert os.path.getsize(os.path.join(run_dir, "scene.blend")) > 10000
    leftovers = [fn for dp, _, fns in os.walk(run_dir) for fn in fns if fn.startswith(".")]
    assert leftovers == []


@pytest.mark.render
def test_tiny_centroids(tiny_run):
    runtime, _, run_dir, job, _ = tiny_run
    r, per_image = centroid_errors(run_dir)
    print("\n%s tiny: %d isolated markers, RMS %.4f px, max %.4f px" % (runtime, len(r), np.sqrt(np.mean(r ** 2)), r.max()))
    assert len(r) >= 12, {k: sorted(v[0]) for k, v in per_image.items()}
    assert np.sqrt(np.mean(r ** 2)) < RMS_PX
    assert r.max() < MAX_PX


@pytest.mark.render
def test_tiny_truth_conventions(tiny_run):
    runtime, _, run_dir, job, _ = tiny_run
    with open(os.path.join(run_dir, "truth", "cameras.json")) as f:
        cams = json.load(f)
    assert [c["name"] for c in cams] == [c["name"] for c in job["cameras"]]
    for c, jc in zip(cams, job["cameras"]):
        W, H = 659, 493
        assert (c["width"], c["height"]) == (W, H) and c["dist"] == [0, 0, 0, 0, 0]
        K = np.array(c["K"])
        f = jc["lens_mm"] * W / jc["sensor_width_mm"]
        assert np.allclose(K, [[f, 0, (W - 1) / 2 - jc["shift_x"] * W], [0, f, (H - 1) / 2 + jc["shift_y"] * W], [0, 0, 1]])
        R = np.array(c["R"])
        Rbw = np.array(jc["rotation"])
        assert np.allclose(R, np.diag([1, -1, -1]) @ Rbw.T, atol=1e-6)
        C = -R.T @ np.array(c["t"])
        assert np.allclose(C, jc["position_mm"], atol=1e-3)
    # markers: body pose * body-frame position
    for cap in job["captures"]:
        with open(os.path.join(run_dir, "truth", "markers", cap["id"] + ".json")) as f:
            mk = json.load(f)
        assert mk["capture"] == cap["id"]
        for m in job["markers"]:
            M = np.array(cap["bodies"][m["body"]])
            want = M[:3, :3] @ m["position_mm"] + M[:3, 3]
            assert np.allclose(mk["markers"][m["label"]], want, atol=1e-3), m["label"]
    with open(os.path.join(run_dir, "truth", "poses.json")) as f:
        poses = json.load(f)
    assert "other.1" in poses
    for cap in job["captures"]:
        for b, M in cap["bodies"].items():
            assert np.allclose(poses[cap["id"]][b], M, atol=1e-3)


@pytest.mark.render
def test_grid_offaxis_centroids_and_ring(grid_run):
    runtime, run_dir, job = grid_run
    r, per_image = centroid_errors(run_dir)
    assert len(r) > 0, "no marker blobs matched"
    e, b = per_image[("grid", "cam1")]
    n = len(job["markers"])
    print("\n%s grid: %d/%d markers, RMS %.4f px, max %.4f px" % (runtime, len(r), n, np.sqrt(np.mean(r ** 2)), r.max()))
    assert len(r) >= n - 4                      # all but perhaps a few cut by the image edge
    assert np.sqrt(np.mean(r ** 2)) < RMS_PX
    assert r.max() < MAX_PX
    # the only other blob is cam2's strobe ring, centred on cam2's projection
    cams = rc.load_truth_cameras(os.path.join(run_dir, "truth", "cameras.json"))
    uv, _ = rc.project(cams["cam1"], [job["cameras"][1]["position_mm"]])
    d = np.hypot(b[:, 0] - uv[0, 0], b[:, 1] - uv[0, 1])
    assert d.min() < 0.5 and b[np.argmin(d), 3] > 1.0      # bright ring blob
    # (single-pixel limb-noise fragments just above the threshold are not blobs)
    assert int(np.sum(b[:, 2] >= 3)) <= n + 1


@pytest.mark.render
def test_resume_rerenders_only_missing_and_is_byte_identical(tiny_run, tmp_path):
    runtime, base, run_dir, job, _ = tiny_run
    first = tree_hashes(run_dir)
    run2 = tmp_path / "RUN"
    shutil.copytree(run_dir, run2)
    victim = os.path.join(str(run2), "renders", "phase1.2", "cam1.exr")
    os.remove(victim)
    stale = os.path.join(str(run2), "renders", "phase1.1", ".cam2.exr.tmp999999999.exr")
    with open(stale, "w") as f:
        f.write("left by a killed job")
    mtimes = {k: os.stat(os.path.join(str(run2), k)).st_mtime_ns for k in first
              if os.path.exists(os.path.join(str(run2), k))}
    job2 = dict(job, run_dir=str(run2))
    p = run_job(runtime, job2, str(tmp_path))
    assert "3 already present" in p.stdout, p.stdout[-2000:]
    rendered = [ln for ln in p.stdout.splitlines() if ln.startswith("[") and " s" in ln and "skipped" not in ln]
    assert len(rendered) == 1 and "phase1.2/cam1" in rendered[0]
    assert not os.path.exists(stale)
    assert tree_hashes(str(run2)) == first
    for k, t in mtimes.items():
        assert os.stat(os.path.join(str(run2), k)).st_mtime_ns == t     # untouched


@pytest.mark.render
@pytest.mark.parametrize("runtime", RUNTIMES)
def test_bad_job_missing_key(runtime, tmp_path):
    job = tiny_job(tmp_path / "RUN")
    del job["cameras"][1]["lens_mm"]
    p = run_job(runtime, job, str(tmp_path), name="bad.json", check=False)
    assert p.returncode == 2
    msg = [ln for ln in p.stderr.splitlines() if "error" in ln]
    assert msg and "lens_mm" in msg[0] and "bad.json" in msg[0] and "cameras[1]" in msg[0]
    assert not (tmp_path / "RUN").exists()


@pytest.mark.render
@pytest.mark.parametrize("mutate,key", [
    (lambda j: j.pop("captures"), "captures"),
    (lambda j: j["captures"][0]["bodies"].pop("leg1"), "leg1"),
    (lambda j: j["markers"][0].update(body="nope"), "markers[0].body"),
    (lambda j: j["bodies"][0]["shapes"][0]["matrix"][0].__setitem__(0, 2.0), "bodies[0].shapes[0].matrix"),
    (lambda j: j.update(samples=0), "samples"),
])
def test_bad_job_variants_bpy(mutate, key, tmp_path):
    job = tiny_job(tmp_path / "RUN")
    mutate(job)
    p = run_job("bpy", job, str(tmp_path), check=False)
    assert p.returncode == 2 and key in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


@pytest.mark.render
@pytest.mark.parametrize("runtime", RUNTIMES)
def test_unwritable_output_dir(runtime, tmp_path):
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("x")
    job = tiny_job(blocker / "RUN")
    p = run_job(runtime, job, str(tmp_path), check=False)
    assert p.returncode == 3
    assert "cannot write output directory" in p.stderr and str(blocker) in p.stderr, p.stderr


@pytest.mark.render
def test_unwritable_output_dir_permissions(tmp_path):
    if os.geteuid() == 0:
        # root ignores permission bits; the not-a-directory case above covers the path
        ro = tmp_path / "ro"
        ro.mkdir()
        job = tiny_job(ro / "RUN")
        job["run_dir"] = "/proc/RUN"              # never writable, even for root
        p = run_job("bpy", job, str(tmp_path), check=False)
    else:
        ro = tmp_path / "ro"
        ro.mkdir()
        os.chmod(ro, 0o555)
        job = tiny_job(ro / "RUN")
        p = run_job("bpy", job, str(tmp_path), check=False)
        os.chmod(ro, 0o755)
    assert p.returncode == 3 and "cannot write output directory" in p.stderr, p.stderr


def test_job_schema_module_without_blender():
    from blender import job as J
    with open(TINY) as f:
        raw = json.load(f)
    j = J.validate_job(copy.deepcopy(raw), TINY)
    assert [b["name"] for b in j["bodies"]].index("rail1") < [b["name"] for b in j["bodies"]].index("carriage1")
    raw["bodies"][1]["parent"] = "leg1"              # rail1 -> leg1 -> carriage1 -> rail1
    with pytest.raises(J.JobError, match="cycle"):
        J.validate_job(raw, TINY)


BLEND_CHECK = r"""
import json, sys
import bpy
import numpy as np
blend, job_path = sys.argv[1], sys.argv[2]
bpy.ops.wm.open_mainfile(filepath=blend)
job = json.load(open(job_path))
scene = bpy.context.scene
worst = 0.0
for cap in job["captures"]:
    scene.frame_set(cap["frame"])
    for name, M in cap["bodies"].items():
        got = np.array(scene.objects["body:" + name].matrix_world)
        got[:3, 3] *= 1000.0
        worst = max(worst, float(np.abs(got - np.array(M)).max()))
print("WORST", worst)
"""


@pytest.mark.render
def test_blend_file_plays_every_capture(tiny_run):
    runtime, base, run_dir, job, _ = tiny_run
    # opened with the bpy 5.0 module in both cases (a 3.4 .blend must load in 5.0)
    job_path = os.path.join(base, "job.json")
    p = subprocess.run([sys.executable, "-c", BLEND_CHECK, os.path.join(run_dir, "scene.blend"), job_path],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    worst = float(p.stdout.split("WORST")[1].split()[0])
    assert worst < 1e-3


@pytest.mark.render
@pytest.mark.parametrize("runtime", RUNTIMES)
def test_region_renders_equal_full_frame(runtime, tmp_path):
    """Region rendering (several cropped Cycles renders composited) is exact:
    with part_samples == samples it gives the full-frame render bit for bit, and
    with part_samples = 1 every pixel near a marker still has the full samples
    while the parts' pixels elsewhere do not. With the probe (the default), on
    this job every pixel that the sensor can see (full render >= 0.0083,
    reconstruction/sensor.py support at the 0.05 floor) is the full render's bit
    for bit (a glint line covering a few % of a pixel could escape a 1-sample
    probe; none does here) and the changed ones stay below render.PROBE_LEVEL."""
    full = tiny_job(tmp_path / "full", regions=False, write_visibility=False)
    same = tiny_job(tmp_path / "same", probe=False, write_visibility=False)
    low = tiny_job(tmp_path / "low", part_samples=1, probe=False, write_visibility=False)
    probed = tiny_job(tmp_path / "probed", write_visibility=False)
    run_job(runtime, full, str(tmp_path / "full"))
    p = run_job(runtime, same, str(tmp_path / "same"))
    q = run_job(runtime, low, str(tmp_path / "low"))
    run_job(runtime, probed, str(tmp_path / "probed"))
    assert "regions," in p.stdout and "regions," in q.stdout, p.stdout   # compositing exercised
    ref, a, b = bh.images(full["run_dir"]), bh.images(same["run_dir"]), bh.images(low["run_dir"])
    c = bh.images(probed["run_dir"])
    assert ref.keys() == a.keys() == b.keys() == c.keys() and len(ref) == 4
    cams = rc.load_truth_cameras(os.path.join(full["run_dir"], "truth", "cameras.json"))
    n_near = 0
    n_seen = 0
    for (cap, cam), img in ref.items():
        assert np.array_equal(a[(cap, cam)], img), (cap, cam)
        seen = img >= 0.0083
        n_seen += int(seen.sum())
        assert np.array_equal(c[(cap, cam)][seen], img[seen]), (cap, cam)
        assert np.all(c[(cap, cam)][~seen & (c[(cap, cam)] != img)] < 0.004), (cap, cam)
        with open(os.path.join(full["run_dir"], "truth", "markers", cap + ".json")) as f:
            mk = json.load(f)["markers"]
        near = np.zeros(img.shape, bool)
        uv, z = rc.project(cams[cam], list(mk.values()))
        for (u, v), depth in zip(uv, z):
            if depth <= 0:
                continue
            ui, vi = int(round(u)), int(round(v))
            if 3 <= ui < img.shape[1] - 3 and 3 <= vi < img.shape[0] - 3:
                near[vi - 3:vi + 4, ui - 3:ui + 4] = True       # well inside the marker's region
        n_near += int(near.sum())
        assert np.array_equal(b[(cap, cam)][near], img[near]), (cap, cam)
        assert np.all(b[(cap, cam)][img == 0] == 0)              # nothing appears where nothing is
    assert n_near > 500 and n_seen > 500
    lit = [(k, img) for k, img in ref.items()]
    assert any(not np.array_equal(b[k], img) for k, img in lit)  # the parts got 1 sample
    assert any(not np.array_equal(c[k], img) for k, img in lit)  # the probe kept 1-sample pixels


@pytest.mark.render
@pytest.mark.parametrize("runtime", RUNTIMES)
def test_dark_parts_are_not_rendered_where_the_sensor_cannot_see_them(runtime, tmp_path):
    """Without glints an IR-dark part 2 m from the camera peaks at 0.002 (materials.py
    PART_DIFFUSE), under materials.DARK_RADIANCE (0.004, half of the 0.0083 a pixel needs
    to reach the sensor's simulation, reconstruction/sensor.py support): its pixels
    get no region and stay 0. Every pixel the sensor can see is the full-frame render's
    bit for bit (the markers hide what is behind them as before), only pixels under
    DARK_RADIANCE change, and the sensor's simulated pixels are the same set."""
    from prs_mocap.reconstruction.sensor import SensorModel
    full = tiny_job(tmp_path / "full", regions=False, glints=False, write_visibility=False)
    dark = tiny_job(tmp_path / "dark", glints=False, part_samples=32, probe=False, write_visibility=False)
    run_job(runtime, full, str(tmp_path / "full"))
    run_job(runtime, dark, str(tmp_path / "dark"))
    ref, got = bh.images(full["run_dir"]), bh.images(dark["run_dir"])
    assert ref.keys() == got.keys() and len(ref) == 4
    sensor = SensorModel()
    n_dropped = 0
    for k, img in ref.items():
        seen = img >= 0.0083
        assert seen.sum() > 100, k                                   # markers (and rings) in view
        assert np.array_equal(got[k][seen], img[seen]), k
        changed = got[k] != img
        assert np.all(img[changed] < 0.004) and np.all(got[k][changed] == 0), k
        n_dropped += int((changed & (img > 0)).sum())
        assert np.array_equal(sensor.simulated_pixels(got[k], 0.05), sensor.simulated_pixels(img, 0.05)), k
    assert n_dropped > 1000          # the parts were really left out (the tiny job's rails, legs, platform)


def test_negative_dark_radiance_or_region_overhead_rejected(tmp_path):
    from blender.job import JobError, validate_job
    for key in ("dark_radiance", "region_overhead_pixel_samples"):
        with pytest.raises(JobError, match=key):
            validate_job(tiny_job(tmp_path, **{key: -1.0}), "tiny_job.json")
    job = validate_job(tiny_job(tmp_path), "tiny_job.json")
    assert job["dark_radiance"] == 0.004 and job["region_overhead_pixel_samples"] == 80000


def test_part_samples_above_samples_rejected(tmp_path):
    from blender.job import JobError, validate_job
    job = tiny_job(tmp_path, part_samples=64)
    with pytest.raises(JobError, match="part_samples"):
        validate_job(job, "tiny_job.json")


@pytest.mark.render
def test_blender_route_survives_foreign_python_on_path(tmp_path, monkeypatch):
    """Debian's Blender takes its Python home from the first python3.X on PATH: a
    bare venv (no numpy) first on PATH broke `--blender /usr/bin/blender` with
    "No module named 'numpy'".  prs_mocap.lab.render launches Blender with its own
    environment (blender_env), so the render succeeds and is the same image."""
    from prs_mocap.lab.render import blender_env, run_job as pipeline_run_job

    venv = tmp_path / "foreign"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    probe = subprocess.run([str(venv / "bin" / "python3"), "-c", "import numpy"], capture_output=True, text=True)
    assert probe.returncode != 0 and "numpy" in probe.stderr          # really a Python without numpy
    monkeypatch.setenv("PATH", str(venv / "bin") + os.pathsep + os.environ["PATH"])
    monkeypatch.setenv("VIRTUAL_ENV", str(venv))
    monkeypatch.setenv("PYTHONPATH", str(venv))
    job = tiny_job(tmp_path / "RUN", samples=4, write_truth=False, write_visibility=False)
    job["captures"] = job["captures"][:1]
    job["captures"][0]["cameras"] = ["cam1"]
    path = tmp_path / "job.json"
    path.write_text(json.dumps(job))
    # the raw command with the inherited environment fails as the user saw it
    raw = subprocess.run(command("blender", str(path)), capture_output=True, text=True, timeout=600)
    assert raw.returncode != 0 and "No module named 'numpy'" in raw.stdout + raw.stderr
    env = blender_env(BLENDER)
    assert "VIRTUAL_ENV" not in env and "PYTHONPATH" not in env
    assert env["PATH"].split(os.pathsep).index(str(venv / "bin")) > env["PATH"].split(os.pathsep).index("/usr/bin")
    lines = []
    pipeline_run_job(path, BLENDER, on_line=lines.append)
    img = rc.read_exr(str(tmp_path / "RUN" / "renders" / "phase1.1" / "cam1.exr"))
    assert img.shape == (493, 659) and float(img.max()) > 0.5, lines[-20:]    # lit marker blobs rendered
    assert any("[1/1] phase1.1/cam1" in ln for ln in lines)
