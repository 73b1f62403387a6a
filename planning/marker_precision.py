"""Marker precision a rendered capture of a scene gives, from its cameras and sensor (a model).

Used by the experiment planner (planning/prediction.py) BEFORE anything is
rendered, so it reads only what a user has: the nominal cameras, the sensor
and blob settings, the marker size and the reconstruction's systematic floor.

Per view (camera c, marker at X, stem normal n):

- visible: in front of the camera, the disc inside the image, and the
  camera not behind the marker's body (n . (C - X)/|C - X| > ``FACING_MIN``:
  the sphere's centre sits stem + radius out from the surface, so it is seen
  somewhat past grazing);
- apparent radius r = f R / d (px) and peak radiance (2000 / d)^2 (the strobe
  strength convention of blender/materials.py: a facing marker at 2 m peaks
  at 1.0; the retroreflected radiance falls as 1/d^2);
- per-frame centroid variance of the intensity-weighted centroid over the
  disc dilated by 1 px (reconstruction/blobs.py, weight floor 0), for the
  image profile peak (1 - (rho/r)^2)^e of reconstruction/synthetic.py in the
  continuum limit: with I in fractions of full scale, var I = k I + k^2
  read^2 + q^2 (k = gain / full_well, q^2 = 1/(12 max_dn^2)),
      var x_c = (k I0 c2 + (k^2 read^2 + q^2) c3) / (I0 c1)^2,
  c1 = pi r^2/(e+1), c2 = pi r^4/(2(e+1)(e+2)), c3 = pi (r+1)^4/4; a view whose
  peak saturates is rejected (``saturation_reject``);
- sigma of the F-frame mean: sqrt(var x_c / F + sigma_sys^2), sigma_sys the
  reconstruction's systematic centroid floor (ReconConfig.sigma_sys_px).

The 3D covariance of the marker is (sum over visible views of J^T J /
sigma^2)^-1, J = d pixel / d X of the nominal pinhole camera, as the
reconstruction's own covariance is formed (reconstruction/triangulation.py).
Units: mm, px; world = base frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prs_mocap.cameras.model import Camera
from prs_mocap.reconstruction.capture import ReconConfig
from prs_mocap.reconstruction.occlusion import body_solids, keep_two_views, view_clearance_mm
from prs_mocap.rig.cameras import opencv_camera
from prs_mocap.rig.scene import Scene

FACING_MIN = -0.3  # cos of ~107 deg between stem normal and the ray to the camera
PROFILE_EDGE = 0.35  # reconstruction/synthetic.py render_markers edge exponent
STROBE_REF_MM = 2000.0  # blender/materials.py: facing marker at 2 m peaks at strength (1.0)


@dataclass(frozen=True)
class CameraArrays:
    """Nominal cameras stacked: K (C,3,3), R (C,3,3), t (C,3) mm, centres (C,3) mm, image W, H."""

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    centres: np.ndarray
    width: int
    height: int


def design_cameras(scene: Scene) -> list[Camera]:
    """The scene's cameras as designed (nominal lens, no distortion), OpenCV convention."""
    sc = scene.cameras
    out = []
    for c in sc.camera:
        K, R, t = opencv_camera(c, sc)
        out.append(Camera(c.name, sc.width, sc.height, K, np.zeros(5), R, t))
    return out


def nominal_cameras(scene: Scene) -> CameraArrays:
    Ks, Rs, ts = zip(*(opencv_camera(c, scene.cameras) for c in scene.cameras.camera))
    R, t = np.array(Rs), np.array(ts)
    return CameraArrays(
        np.array(Ks),
        R,
        t,
        -np.einsum("cba,cb->ca", R, t),
        scene.cameras.width,
        scene.cameras.height,
    )


def frame_centroid_sigma_px(
    scene: Scene, radius_px: np.ndarray, peak_radiance: np.ndarray
) -> np.ndarray:
    """Per-frame, per-axis centroid sigma (px) of a marker disc; inf where it saturates or
    vanishes."""
    s = scene.sensor
    if not s.noise:
        return np.zeros_like(np.asarray(radius_px, float))
    max_dn = (1 << s.adc_bits) - 1
    k = s.gain / s.full_well_e  # fraction of full scale per electron
    e = PROFILE_EDGE
    r = np.asarray(radius_px, float)
    mu_peak = np.asarray(peak_radiance, float) * s.electrons_per_unit + s.dark_e
    I0 = mu_peak * k
    c1 = np.pi * r**2 / (e + 1)
    c2 = np.pi * r**4 / (2 * (e + 1) * (e + 2))
    c3 = np.pi * (r + 1) ** 4 / 4
    b = k**2 * s.read_noise_e**2 + 1.0 / (12 * max_dn**2)
    with np.errstate(divide="ignore", invalid="ignore"):
        var = (k * I0 * c2 + b * c3) / (I0 * c1) ** 2
    sig = np.sqrt(var)
    bad = (I0 < scene.blobs.threshold) | (c1 < scene.blobs.min_area_px)
    if scene.blobs.saturation_reject:
        bad |= mu_peak >= 0.999 * s.full_well_e
    return np.where(bad, np.inf, sig)


def view_sigmas(
    scene: Scene,
    cams: CameraArrays,
    X: np.ndarray,
    normals: np.ndarray,
    sigma_sys_px: float | None = None,
    clear: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(sigma (..., C) px of the capture mean, inf where not seen; Xc (..., C, 3) camera
    coordinates mm).

    X, normals: (..., 3) world marker centres (mm) and stem normals.  ``clear``: (..., C)
    each view's clearance from the design's bodies less the reconstruction's margins
    (reconstruction/occlusion.py view_clearance_mm); the views it puts at risk are not
    seen, riskiest first while a marker keeps two (as the reconstruction drops them).
    """
    sys = ReconConfig().sigma_sys_px if sigma_sys_px is None else sigma_sys_px
    Xc = np.einsum("cab,...b->...ca", cams.R, X) + cams.t
    z = Xc[..., 2]
    d = np.linalg.norm(X[..., None, :] - cams.centres, axis=-1)
    f = cams.K[:, 0, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = f * Xc[..., 0] / z + cams.K[:, 0, 2]
        v = cams.K[:, 1, 1] * Xc[..., 1] / z + cams.K[:, 1, 2]
        r = f * (scene.markers.diameter_mm / 2) / d
        sf = frame_centroid_sigma_px(scene, r, (STROBE_REF_MM / d) ** 2)
    ray = (cams.centres - X[..., None, :]) / d[..., None]
    facing = np.einsum("...a,...ca->...c", normals, ray) > FACING_MIN
    inside = (
        (z > 0) & (u > r + 1) & (v > r + 1) & (u < cams.width - r - 2) & (v < cams.height - r - 2)
    )
    sig = np.sqrt(sf**2 / scene.sensor.frames + sys**2)
    seen = inside & facing & np.isfinite(sf)
    if clear is not None:
        seen = keep_two_views(seen, clear)
    return np.where(seen, sig, np.inf), Xc


def design_clearances(
    scene: Scene, design, cams: CameraArrays, q: np.ndarray, X: np.ndarray
) -> np.ndarray:
    """(N, M, C) clearance (mm) of each view of markers X (N, M, 3) at commanded q (N, 3)
    from the design's bodies (prs_mocap.rig.bodies.shapes, posed by the design kinematics) less
    the reconstruction's hidden and glint margins (ReconConfig): negative at risk."""
    from prs_mocap.rig.bodies import body_transforms, shapes
    from prs_mocap.rig.kinematics import UnreachablePose, forward

    cfg = ReconConfig()
    body_shapes = shapes(scene, design)
    out = np.full(X.shape[:-1] + (len(cams.centres),), np.inf)
    for k, qk in enumerate(np.asarray(q, float)):
        try:
            T = body_transforms(design, qk, forward(design, qk, check=False))
        except UnreachablePose:  # planned poses are reachable; a stray one hides nothing
            continue
        out[k] = view_clearance_mm(
            cams.centres,
            X[k],
            scene.markers.diameter_mm / 2,
            body_solids(body_shapes, T),
            cfg.hidden_margin_mm,
            cfg.glint_margin_mm,
        ).T
    return out


def marker_covariances(
    scene: Scene,
    cams: CameraArrays,
    X: np.ndarray,
    normals: np.ndarray,
    sigma_sys_px: float | None = None,
    clear: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(cov (..., 3, 3) mm^2 of each triangulated capture-mean marker, views (...,) count).

    Markers seen by fewer than two cameras get an infinite covariance (nan-free:
    the information matrix is returned as zero through ``information``).
    """
    info, n = marker_information(scene, cams, X, normals, sigma_sys_px, clear)
    cov = np.full(info.shape, np.inf)
    ok = n >= 2
    cov[ok] = np.linalg.inv(info[ok])
    return cov, n


def marker_information(
    scene: Scene,
    cams: CameraArrays,
    X: np.ndarray,
    normals: np.ndarray,
    sigma_sys_px: float | None = None,
    clear: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(information (..., 3, 3) 1/mm^2 = sum J^T J / sigma^2 over the views, views (...,) count).

    Zero information where fewer than two cameras see the marker.
    """
    sig, Xc = view_sigmas(scene, cams, X, normals, sigma_sys_px, clear)
    seen = np.isfinite(sig)
    z = Xc[..., 2]
    fx, fy = cams.K[:, 0, 0], cams.K[:, 1, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        # d (u, v) / d Xc, then through R to world
        Jc = np.zeros(Xc.shape[:-1] + (2, 3))
        Jc[..., 0, 0] = fx / z
        Jc[..., 0, 2] = -fx * Xc[..., 0] / z**2
        Jc[..., 1, 1] = fy / z
        Jc[..., 1, 2] = -fy * Xc[..., 1] / z**2
    J = np.einsum("...cij,cjk->...cik", np.where(seen[..., None, None], Jc, 0.0), cams.R)
    w = np.where(seen, 1.0 / np.where(seen, sig, 1.0) ** 2, 0.0)
    info = np.einsum("...c,...cia,...cib->...ab", w, J, J)
    n = seen.sum(axis=-1)
    info[n < 2] = 0.0
    return info, n


def planned_camera_covariance(scene: Scene, frames: int | None = None):
    """The world-frame covariance the scene's camera calibration will give (a model,
    before anything is rendered): its wand wave and L-frame seen by the nominal
    cameras (cameras/calibration/covariance.py predicted_camera_covariance).

    Wand views: one sensor frame each (the wand moves), sigma per axis the RMS over
    the wave's views of the per-frame centroid sigma of a wand marker
    (frame_centroid_sigma_px) and the systematic floor; the L-frame's mean centroids
    weighted as the calibration weights them (WandCalConfig.lframe_sigma_px).
    ``frames`` overrides ``[wand] frames``.  Returns a CameraCovariance.
    """
    from prs_mocap.cameras.calibration.covariance import predicted_camera_covariance
    from prs_mocap.cameras.calibration.wand import WandCalConfig
    from prs_mocap.rig.calibration_objects import lframe, wand_wave

    cams = design_cameras(scene)
    wave = wand_wave(scene, frames)
    cfg = WandCalConfig.for_scene(scene)
    markers = wave.markers
    if cfg.held_out_every > 1:  # every n-th frame is held out of the bundle (a length check)
        keep = np.ones(len(markers), bool)
        keep[cfg.held_out_every - 1 :: cfg.held_out_every] = False
        markers = markers[keep]
    ca = nominal_cameras(scene)
    X = markers.reshape(-1, 3)
    d = np.linalg.norm(X[:, None, :] - ca.centres, axis=-1)  # (N, C)
    r = ca.K[:, 0, 0] * (scene.wand.marker_diameter_mm / 2) / d
    sf = frame_centroid_sigma_px(scene, r, (STROBE_REF_MM / d) ** 2)
    sys = ReconConfig().sigma_sys_px
    Xc = np.einsum("cab,nb->nca", ca.R, X) + ca.t
    seen = (Xc[..., 2] > 0) & np.isfinite(sf)
    sigma = float(np.sqrt(np.mean(sf[seen] ** 2 + sys**2))) if np.any(seen) else sys
    return predicted_camera_covariance(
        cams,
        markers,
        scene.wand.length_mm,
        lframe(scene).world,
        sigma,
        cfg.lframe_sigma_px,
        radial_terms=cfg.radial_terms,
    )
