"""Camera-calibration objects, as a Vicon system uses them: the L-frame and the wand.

- The L-frame (static capture ``lframe``): markers on two perpendicular arms of
  unequal lengths lying on the base plane.  Its frame: origin at the corner of
  the arms on the floor, x along the long arm, y along the short arm, z up; the
  marker centres are at z = ``marker_height_mm``.  It is placed on the base frame by
  ``[lframe] offset_mm`` and ``yaw_deg`` plus seeded hand-placement errors; its
  frame IS the world frame (docs/architecture.md; identity placement: the base
  frame).  Labels ``lframe.<j>``: the x-arm markers in the order given, then the
  y-arm markers.
- The wand (dynamic capture, ``[wand] frames`` captures ``wand.<k>``, k = 1..N):
  two markers ``wand.1``, ``wand.2`` at +-length/2 on the body z axis, joined by a
  thin rod.  Poses are seeded and random: centre and direction uniform (direction
  on the sphere, so the wave is not planar), both marker centres inside the
  ``[wand]`` volume box, and both markers inside the image of at least
  ``min_views`` of the scene's cameras (nominal look-at cameras).

Units: mm, world = manipulator base frame.  numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from prs_mocap.common.rng import stable_rng

from prs_mocap.rig.cameras import opencv_camera
from prs_mocap.rig.scene import Scene, SceneError

WAND_BODY = "wand"
LFRAME_BODY = "lframe"
WAND_CAPTURE = "wand"  # wand frame k is capture "wand.<k>"
LFRAME_CAPTURE = "lframe"
WAND_STEM_MM = 2.0  # stem between the rod end and the wand marker sphere


def wand_capture_id(k: int) -> str:
    return f"{WAND_CAPTURE}.{k}"


def _rng(scene: Scene, what: str) -> np.random.Generator:
    return stable_rng(scene.seed, scene.wand.seed, what)


# ------------------------------------------------------------------ L-frame


@dataclass(frozen=True, eq=False)
class LFrameModel:
    labels: tuple[str, ...]
    local: np.ndarray  # (n, 3) marker centres in the L-frame frame (mm)
    placement: np.ndarray  # 4x4 L-frame frame -> base frame (mm)

    @property
    def world(self) -> np.ndarray:
        """(n, 3) marker centres in the base frame (mm); in the world frame they are ``local``."""
        return self.local @ self.placement[:3, :3].T + self.placement[:3, 3]


def _axis_angle(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle_rad) * Kx + (1 - math.cos(angle_rad)) * Kx @ Kx


def lframe(scene: Scene) -> LFrameModel:
    """The scene's L-frame; ``placement`` (L-frame frame -> base frame) is the nominal
    ``offset_mm``/``yaw_deg`` with the seeded hand-placement errors: x, y offset, yaw
    and a tilt about a random horizontal axis (an uneven floor)."""
    lf = scene.lframe
    pts = [(x, 0.0, lf.marker_height_mm) for x in lf.x_arm_markers_mm]
    pts += [(0.0, y, lf.marker_height_mm) for y in lf.y_arm_markers_mm]
    local = np.array(pts, float)
    # every error is drawn even when its sigma is 0, so each sigma moves only its own error
    e = stable_rng(scene.seed, "lframe placement").standard_normal(5)
    a = math.radians(lf.yaw_deg + lf.placement_yaw_deg * e[2])
    tilt_axis = np.array([math.cos(e[3]), math.sin(e[3]), 0.0])
    T = np.eye(4)
    T[:3, :3] = _axis_angle(tilt_axis, math.radians(lf.placement_tilt_deg * e[4])) @ np.array(
        [[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]]
    )
    T[:3, 3] = np.asarray(lf.offset_mm, float) + lf.placement_offset_mm * np.array(
        [e[0], e[1], 0.0]
    )
    return LFrameModel(tuple(f"lframe.{j + 1}" for j in range(len(local))), local, T)


def lframe_strays(scene: Scene, clearance_mm: float = 60.0) -> np.ndarray:
    """(k, 3) world centres (mm) of ``[lframe] stray_markers`` stray reflective markers:
    seeded, in a box around the L-frame (its frame: x -300..700, y -400..500,
    z marker height..400), at least clearance_mm from the L-frame's markers and
    from each other, so each is its own blob."""
    lf, model = scene.lframe, lframe(scene)
    rng = _rng(scene, "lframe strays")
    pts: list[np.ndarray] = []
    lo, hi = np.array([-300.0, -400.0, lf.marker_height_mm]), np.array([700.0, 500.0, 400.0])
    for _ in range(1000 * max(1, lf.stray_markers)):
        if len(pts) == lf.stray_markers:
            break
        p = rng.uniform(lo, hi)
        taken = np.concatenate([model.local, np.array(pts).reshape(-1, 3)])
        if np.linalg.norm(taken - p, axis=1).min() >= clearance_mm:
            pts.append(p)
    local = np.array(pts).reshape(-1, 3)
    return local @ model.placement[:3, :3].T + model.placement[:3, 3]


def world_from_base(scene: Scene) -> np.ndarray:
    """4x4 base frame -> world frame (the L-frame's): every truth file is in it."""
    return np.linalg.inv(lframe(scene).placement)


def lframe_stem_mm(scene: Scene) -> float:
    lf = scene.lframe
    stem = lf.marker_height_mm - lf.bar_height_mm - lf.marker_diameter_mm / 2
    if stem < 0:
        raise SceneError(
            f"[lframe] marker_height_mm ({lf.marker_height_mm:g}) is below the bar top plus the "
            f"marker radius ({lf.bar_height_mm + lf.marker_diameter_mm / 2:g})"
        )
    return stem


def lframe_shapes(scene: Scene) -> list[dict]:
    """Box arms in the L-frame body frame (render-job shape layout)."""
    lf = scene.lframe
    w, h = lf.bar_width_mm, lf.bar_height_mm
    lx = max(lf.x_arm_markers_mm) + w  # from -w/2 to max + w/2
    ly = max(lf.y_arm_markers_mm) + w / 2  # from w/2 to max + w/2
    Tx = np.eye(4)
    Tx[:3, 3] = (lx / 2 - w / 2, 0.0, h / 2)
    Ty = np.eye(4)
    Ty[:3, 3] = (0.0, w / 2 + ly / 2, h / 2)
    return [
        {"kind": "box", "size_mm": [lx, w, h], "matrix": Tx.tolist()},
        {"kind": "box", "size_mm": [w, ly, h], "matrix": Ty.tolist()},
    ]


# ------------------------------------------------------------------ wand


@dataclass(frozen=True, eq=False)
class WandWave:
    """poses[k-1] is the 4x4 world matrix (mm) of the wand body in capture wand.<k>."""

    length_mm: float
    poses: np.ndarray  # (N, 4, 4)

    @property
    def ids(self) -> list[str]:
        return [wand_capture_id(k + 1) for k in range(len(self.poses))]

    @property
    def local(self) -> np.ndarray:
        h = self.length_mm / 2
        return np.array([[0.0, 0.0, h], [0.0, 0.0, -h]])

    @property
    def markers(self) -> np.ndarray:
        """(N, 2, 3) world marker centres (mm): [:, 0] is wand.1, [:, 1] wand.2."""
        return (
            np.einsum("nij,mj->nmi", self.poses[:, :3, :3], self.local) + self.poses[:, None, :3, 3]
        )

    @property
    def centres(self) -> np.ndarray:
        return self.poses[:, :3, 3]

    @property
    def directions(self) -> np.ndarray:
        return self.poses[:, :3, 2]


def wand_rod_offset_mm(scene: Scene) -> float:
    """Distance from the marker axis to the rod axis (mm): the rod sits below the markers."""
    w = scene.wand
    return WAND_STEM_MM + w.marker_diameter_mm / 2 + w.rod_diameter_mm / 2


def wand_shapes(scene: Scene) -> list[dict]:
    """A T-style wand: the markers sit on short stems on top (+x) of a rod along z,
    so that a camera above the wand never sees the rod across a marker (a rod
    between the markers would bite into the far marker's image and bias the
    wand length)."""
    w = scene.wand
    T = np.eye(4)
    T[0, 3] = -wand_rod_offset_mm(scene)
    return [
        {
            "kind": "cylinder",
            "radius_mm": w.rod_diameter_mm / 2,
            "length_mm": w.length_mm + w.marker_diameter_mm,
            "matrix": T.tolist(),
        }
    ]


def _look_at_projector(scene: Scene):
    """Nominal pinhole projection of every scene camera (numpy only, for visibility)."""
    c = scene.cameras
    W, H = c.width, c.height
    cams = []
    for spec in c.camera:
        K, R, t = opencv_camera(spec, c)
        cams.append((R, np.asarray(spec.position_mm, float), K[0, 0], K[0, 2], K[1, 2]))

    def n_views(X: np.ndarray, margin: float) -> int:
        n = 0
        for R, C, fx, cx, cy in cams:
            Xc = (X - C) @ R.T
            if np.any(Xc[:, 2] <= 0):
                continue
            u = fx * Xc[:, 0] / Xc[:, 2] + cx
            v = fx * Xc[:, 1] / Xc[:, 2] + cy
            if np.all(
                (u >= margin) & (u <= W - 1 - margin) & (v >= margin) & (v <= H - 1 - margin)
            ):
                n += 1
        return n

    return n_views


MAX_WAND_ELEVATION_SIN = 0.7


def wand_wave(
    scene: Scene,
    frames: int | None = None,
    min_views: int = 2,
    margin_px: float = 12.0,
    planar_z_mm: float | None = None,
) -> WandWave:
    """The seeded wand wave of a scene (``frames`` overrides ``[wand] frames``).

    ``planar_z_mm`` (tests only): a degenerate wave, every wand horizontal with its
    centre at that height, i.e. all marker positions in one plane.
    """
    w = scene.wand
    n = w.frames if frames is None else int(frames)
    lo, hi = np.asarray(w.volume_min_mm, float), np.asarray(w.volume_max_mm, float)
    rng = _rng(scene, "wand")
    n_views = _look_at_projector(scene)
    h = w.length_mm / 2
    poses = []
    tries = 0
    while len(poses) < n:
        tries += 1
        if tries > 10000 + 200 * n:
            raise SceneError(
                f"[wand]: cannot place {n} wand poses inside the volume seen by >= {min_views} "
                f"cameras (volume too small for the wand length?)"
            )
        c = rng.uniform(lo, hi)
        d = rng.standard_normal(3)
        if planar_z_mm is not None:
            c[2] = planar_z_mm
            d[2] = 0.0
        d /= np.linalg.norm(d)
        if abs(d[2]) > MAX_WAND_ELEVATION_SIN:  # held within ~45 deg of level, markers up
            continue
        X = np.array([c + h * d, c - h * d])
        if np.any(X < lo) or np.any(X > hi):
            continue
        if n_views(X, margin_px) < min_views:
            continue
        T = np.eye(4)
        x = np.array([0.0, 0.0, 1.0]) - d[2] * d  # marker side faces up, toward the cameras
        x /= np.linalg.norm(x)
        T[:3, :3] = np.column_stack([x, np.cross(d, x), d])
        T[:3, 3] = c
        poses.append(T)
    return WandWave(w.length_mm, np.array(poses))
