"""Scene specification: the TOML file that describes one virtual laboratory.

Every section is a frozen dataclass whose fields are the TOML keys; the
dataclass field metadata carries the allowed range, so the schema lives in one
place.  The loader validates every key: a missing key, a wrong type, an
out-of-range value or an unknown key raises :class:`SceneError` with a one-line
message that names the file, the key and what was expected.

Units: millimetres and degrees as the key names say (``*_mm``, ``*_deg``);
the world frame is the manipulator base frame (z up, leg 1 on +x; docs/architecture.md).
Every key, its unit and default: docs/user-guide.md, "Scene files".
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from prs_mocap.common.errors import MocapError
from prs_mocap.common.io import tomllib

_REQUIRED = dataclasses.MISSING


class SceneError(MocapError, ValueError):
    """A scene file that cannot be used; the message is one line."""


def _f(
    default: Any = _REQUIRED,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    n: int | None = None,
    choices: tuple | None = None,
    doc: str = "",
) -> Any:
    """Field with its validation rule in the metadata."""
    meta = dict(gt=gt, ge=ge, lt=lt, le=le, n=n, choices=choices, doc=doc)
    if isinstance(default, (list, tuple)):
        return field(default_factory=lambda d=tuple(default): d, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True, kw_only=True)
class Manipulator:
    """Design (nominal) geometry of the 3-PRS (the reproduction geometry: docs/architecture.md)."""

    rail_radius_mm: float = _f(gt=0, doc="radial distance of revolute axis i at q = 0")
    rail_azimuth_deg: tuple[float, ...] = _f(n=3, doc="azimuth of leg i about +z")
    axis_height_mm: float = _f(doc="z of the revolute axes")
    leg_length_mm: float = _f(gt=0)
    platform_radius_mm: float = _f(gt=0)
    q_min_mm: float = _f()
    q_max_mm: float = _f()
    q_home_mm: float = _f(doc="Phase II hold position, mid travel")
    max_tilt_deg: float = _f(gt=0, lt=90, doc="workspace limit on platform tilt")
    min_leg_elevation_deg: float = _f(
        ge=0, lt=90, doc="singularity margin: leg above the base plane"
    )


@dataclass(frozen=True, kw_only=True)
class Tolerances:
    """Standard deviations of the manufacturing and assembly errors (0: ideal)."""

    rail_direction_deg: float = _f(0.0, ge=0, le=5)
    rail_position_mm: float = _f(0.0, ge=0, le=10)
    revolute_axis_deg: float = _f(0.0, ge=0, le=5)
    leg_length_mm: float = _f(0.0, ge=0, le=10)
    platform_joint_mm: float = _f(0.0, ge=0, le=10)
    actuator_offset_mm: float = _f(0.0, ge=0, le=10)


@dataclass(frozen=True, kw_only=True)
class Bodies:
    """Sizes of the rigid bodies' meshes (mm); markers sit on these surfaces."""

    leg_radius_mm: float = _f(12.0, gt=0)
    platform_thickness_mm: float = _f(16.0, gt=0)
    platform_margin_mm: float = _f(25.0, ge=0, doc="disc radius beyond the spherical joints")
    carriage_size_mm: tuple[float, ...] = _f(
        (70.0, 90.0, 36.0), n=3, doc="along rail, across rail, height"
    )
    rail_size_mm: tuple[float, ...] = _f((50.0, 24.0), n=2, doc="width, height below the carriage")
    rail_margin_mm: float = _f(60.0, ge=0, doc="rail length beyond the travel at each end")


@dataclass(frozen=True, kw_only=True)
class Markers:
    """Marker counts per body (paper's Figure 4 by default) and marker size."""

    diameter_mm: float = _f(14.0, gt=0, le=50)
    stem_length_mm: float = _f(8.0, ge=0, le=100)
    platform: int = _f(3, ge=0, le=20)
    leg: int = _f(3, ge=0, le=20)
    carriage: int = _f(2, ge=0, le=20)
    rail: int = _f(2, ge=0, le=20)
    layout_seed: int = _f(0, ge=0, doc="added to the scene seed for the marker layout")
    layout_base_seed: int | None = _f(
        None,
        ge=0,
        doc="seed of the marker layout in place of the scene "
        "seed (default: the scene seed); `prs-mocap study` pins it so that "
        "its draws share one designed layout",
    )
    placement_mm: float = _f(
        0.0, ge=0, le=10, doc="sigma of each marker centre's gluing error, per axis"
    )


CAPTURE_KINDS = ("phase1", "phase2", "general", "validation")


@dataclass(frozen=True, kw_only=True)
class CaptureSpec:
    """One explicitly planned static capture ([[schedule.capture]], e.g. from `prs-mocap plan`).

    kind phase1 | phase2 | general | validation; ids phase1.<k>, phase2.<leg>.<k>,
    general.<k>, validation.<k>.  Validation captures are not calibrated on: the
    calibrated model is checked against them."""

    id: str = _f()
    kind: str = _f(choices=CAPTURE_KINDS)
    q_mm: tuple[float, ...] = _f(n=3, doc="commanded actuator displacements")


@dataclass(frozen=True, kw_only=True)
class Schedule:
    """Capture plan: Phase I and II captures per session, validation poses; or, when
    ``capture`` lists captures, exactly those calibration captures (phase1_captures and
    phase2_captures are then unused) plus the drawn validation poses, or the listed
    ones when the list has validation captures (validation_captures is then unused)."""

    phase1_captures: int = _f(5, ge=1, le=200)
    phase2_captures: int = _f(5, ge=1, le=200)
    validation_captures: int = _f(5, ge=0, le=500)
    phase2_margin_mm: float = _f(
        0.0, ge=0, doc="kept from each end of the free leg's allowed travel"
    )
    validation_base_seed: int | None = _f(
        None,
        ge=0,
        doc="seed of the drawn validation poses in place of the scene seed (default: the "
        "scene seed); `prs-mocap study` pins it so that its draws share one plan",
    )
    capture: tuple[CaptureSpec, ...] = _f((), doc="[[schedule.capture]] tables: an explicit plan")


@dataclass(frozen=True, kw_only=True)
class Render:
    """Cycles settings. Samples are per pixel where a marker can be (its centroid
    is the measurement; render error ~0.007 px RMS at 32, benchmarks/bench_render.py),
    part_samples elsewhere (IR-dark parts, glints, strobe rings; never above samples)."""

    samples: int = _f(32, ge=1, le=4096)
    part_samples: int = _f(4, ge=1, le=4096)
    glints: bool = _f(True)
    strobe_radius_mm: float = _f(40.0, gt=0)


@dataclass(frozen=True, kw_only=True)
class Sensor:
    """IR sensor model (used by reconstruction/sensor.py)."""

    frames: int = _f(120, ge=1, le=10000)
    rate_hz: float = _f(60.0, gt=0)
    # effective values: they give a centroid scatter of ~0.03 px, hence a per-frame
    # 3D scatter of the order of the paper's +-0.2 mm (reconstruction tests)
    electrons_per_unit: float = _f(120.0, gt=0)
    full_well_e: float = _f(200.0, gt=0)
    read_noise_e: float = _f(2.0, ge=0)
    adc_bits: int = _f(10, ge=1, le=16)
    gain: float = _f(1.0, gt=0)
    dark_e: float = _f(0.0, ge=0)
    noise: bool = _f(True, doc="false: noise-free frames (for accuracy studies)")


@dataclass(frozen=True, kw_only=True)
class Blobs:
    threshold: float = _f(0.15, gt=0, lt=1)
    min_area_px: int = _f(4, ge=1)
    max_area_px: int = _f(400, ge=1)
    min_circularity: float = _f(0.6, ge=0, le=1)
    saturation_reject: bool = _f(True)


@dataclass(frozen=True, kw_only=True)
class CameraSpec:
    """One IR camera.  Looks from position to target with world +z up."""

    name: str = _f()
    position_mm: tuple[float, ...] = _f(n=3)
    target_mm: tuple[float, ...] = _f(n=3)
    lens_mm: float = _f(gt=0)
    shift_x: float = _f(0.0, gt=-1, lt=1)
    shift_y: float = _f(0.0, gt=-1, lt=1)


@dataclass(frozen=True, kw_only=True)
class CameraTolerances:
    """Errors of the lab's cameras against the nominal [cameras] section, drawn per
    camera with the scene seed (render side only: the nominal values stay what the
    user knows, the truth is the drawn camera).  0 everywhere: ideal pinholes."""

    focal_pct: float = _f(0.0, ge=0, le=10, doc="sigma of the focal length error (%)")
    principal_point_px: float = _f(
        0.0, ge=0, le=50, doc="sigma of each principal point coordinate (px)"
    )
    # a 12 mm machine-vision lens on a 659 x 493 sensor bends a corner point by a few px;
    # the signs alternate over the cameras (even index barrel, odd pincushion)
    distortion_corner_px: float = _f(
        0.0, ge=0, le=30, doc="radial distortion at the image corner (px)"
    )
    distortion_spread: float = _f(
        0.25, ge=0, lt=1, doc="relative half-range of that magnitude over the cameras"
    )
    position_mm: float = _f(0.0, ge=0, le=100, doc="sigma of each camera-centre coordinate (mm)")
    rotation_deg: float = _f(
        0.0, ge=0, le=10, doc="sigma of the mounting rotation (deg, random axis)"
    )


@dataclass(frozen=True, kw_only=True)
class Cameras:
    width: int = _f(659, ge=8)
    height: int = _f(493, ge=8)
    pixel_um: float = _f(9.9, gt=0)
    # the lens model the camera calibration fits (what the user knows of the lenses)
    radial_terms: int = _f(
        2, ge=1, le=2, doc="radial distortion terms estimated: 1 (k1) or 2 (k1, k2)"
    )
    camera: tuple[CameraSpec, ...] = _f(doc="[[cameras.camera]] tables")

    @property
    def sensor_width_mm(self) -> float:
        return self.width * self.pixel_um * 1e-3


@dataclass(frozen=True, kw_only=True)
class Wand:
    """Dynamic calibration wand: two markers at a known centre distance, waved
    through a box (world mm) for ``frames`` captures ``wand.<k>`` (k = 1..frames)."""

    length_mm: float = _f(240.0, gt=0, le=2000, doc="marker centre to marker centre")
    # rendered default scene: a +-450 x 500 mm box, 300 frames gave 0.94 mm, 0.032 deg
    # (principal point and rotation trade off while the wand stays mid-image); a box
    # that reaches the image edges, +-650 x 700 mm, 500 frames: 0.66 mm, 0.019 deg;
    # the rest is the principal point, held by the number of frames (a Vicon wave has thousands)
    frames: int = _f(800, ge=2, le=5000)
    volume_min_mm: tuple[float, ...] = _f((-650.0, -650.0, 0.0), n=3)
    volume_max_mm: tuple[float, ...] = _f((650.0, 650.0, 700.0), n=3)
    marker_diameter_mm: float = _f(14.0, gt=0, le=50)
    rod_diameter_mm: float = _f(6.0, gt=0, le=50)
    seed: int = _f(0, ge=0, doc="added to the scene seed for the wand wave")
    # a moving wand is seen in single sensor frames (~0.05 px centroid noise), so
    # the render's sampling noise at 8 samples (~0.02 px) is not what limits it
    samples: int = _f(8, ge=1, le=4096, doc="Cycles samples of the wand renders")


@dataclass(frozen=True, kw_only=True)
class LFrame:
    """Static calibration L-frame: markers on two perpendicular arms of unequal
    lengths; its frame (origin at the arms' corner on the floor, x along the long
    arm, z up) is placed at ``offset_mm`` rotated by ``yaw_deg`` about the base z,
    plus the seeded ``placement_*`` errors.  The world frame is the L-frame's (as a
    Vicon system defines it); all placement values 0 (default): it is the base frame."""

    x_arm_markers_mm: tuple[float, ...] = _f(
        (0.0, 160.0, 400.0), doc="marker x positions on the x arm (0: corner)"
    )
    # three markers on each arm: the tilt about the long arm is held by the y arm's
    # spread (110, 260: 0.0020-0.0027 deg and 1.18-1.34x the truth cameras' marker
    # error over three noise draws of the rendered default scene; 110, 260, 340:
    # 0.0006-0.0018 deg and 1.07-1.24x)
    y_arm_markers_mm: tuple[float, ...] = _f(
        (110.0, 260.0, 340.0), doc="marker y positions on the y arm"
    )
    marker_height_mm: float = _f(
        26.0, gt=0, le=500, doc="z of the marker centres in the L-frame frame"
    )
    marker_diameter_mm: float = _f(14.0, gt=0, le=50)
    bar_width_mm: float = _f(25.0, gt=0)
    bar_height_mm: float = _f(12.0, gt=0)
    offset_mm: tuple[float, ...] = _f((0.0, 0.0, 0.0), n=3)
    yaw_deg: float = _f(0.0, ge=-360, le=360)
    # laid by hand (seeded draws; 0: exactly at offset_mm, yaw_deg): the world frame is
    # the L-frame's, so these move every truth file against the base frame
    placement_offset_mm: float = _f(
        0.0, ge=0, le=100, doc="sigma of the x and y placement error (mm)"
    )
    placement_yaw_deg: float = _f(0.0, ge=0, le=10, doc="sigma of the yaw placement error (deg)")
    placement_tilt_deg: float = _f(
        0.0, ge=0, le=2, doc="sigma of the tilt of an uneven floor (deg)"
    )
    # one static capture sets the world frame of every camera, so neither its render
    # error (0.0071 px at 32 samples, 0.0047 at 256, 0.0046 at 1024: a floor) nor its
    # sensor noise (0.044 px per frame) is averaged away by anything else, and a
    # rotation of 0.003 deg moves the manipulator's markers by 0.015 mm.  A Vicon
    # L-frame capture lasts 10-20 s (1200 frames at 60-120 Hz: 1.49 -> 1.33x the
    # truth cameras' marker error, rendered default scene); ~1 s per camera at 1024 samples
    samples: int = _f(1024, ge=1, le=4096, doc="Cycles samples of the L-frame render")
    frames: int = _f(
        1200,
        ge=1,
        le=20000,
        doc="sensor frames of the L-frame capture (static; their mean centroids)",
    )
    # stray reflections in the L-frame capture (render side only: the analysis is
    # not told): loose markers of another object near the L-frame, seeded
    stray_markers: int = _f(
        0, ge=0, le=64, doc="stray reflective markers rendered in the L-frame capture"
    )


@dataclass(frozen=True, kw_only=True)
class Scene:
    name: str = _f()
    seed: int = _f(ge=0)
    manipulator: Manipulator = _f()
    cameras: Cameras = _f()
    tolerances: Tolerances = _f(None)
    camera_tolerances: CameraTolerances = _f(None)
    bodies: Bodies = _f(None)
    markers: Markers = _f(None)
    schedule: Schedule = _f(None)
    render: Render = _f(None)
    sensor: Sensor = _f(None)
    blobs: Blobs = _f(None)
    wand: Wand = _f(None)
    lframe: LFrame = _f(None)
    path: str = field(default="", compare=False)


# ---------------------------------------------------------------- loading


def _expect(meta: dict, base: str) -> str:
    parts = [base]
    for k, sym in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
        if meta.get(k) is not None:
            parts.append(f"{sym} {meta[k]:g}")
    return " ".join(parts)


def _check_range(where: str, v: float, meta: dict) -> None:
    ok = (
        (meta["gt"] is None or v > meta["gt"])
        and (meta["ge"] is None or v >= meta["ge"])
        and (meta["lt"] is None or v < meta["lt"])
        and (meta["le"] is None or v <= meta["le"])
    )
    if not ok or (isinstance(v, float) and not math.isfinite(v)):
        raise SceneError(f"{where}: expected {_expect(meta, 'a value')}, got {v!r}")


def _scalar(where: str, v: Any, tp: type, meta: dict) -> Any:
    if tp is bool:
        if not isinstance(v, bool):
            raise SceneError(f"{where}: expected true or false, got {v!r}")
        return v
    if tp is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise SceneError(f"{where}: expected {_expect(meta, 'an integer')}, got {v!r}")
        _check_range(where, v, meta)
        return v
    if tp is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise SceneError(f"{where}: expected {_expect(meta, 'a number')}, got {v!r}")
        _check_range(where, float(v), meta)
        return float(v)
    if tp is str:
        if not isinstance(v, str) or not v.strip():
            raise SceneError(f"{where}: expected a non-empty string, got {v!r}")
        return v
    raise TypeError(tp)


def check_keys(data: dict, known: Iterable[str], where: str, file: str) -> None:
    """Refuse a key of table ``where`` ("" the top level, "sensor", "markers") that is not
    in ``known``: SceneError naming ``file`` and the key.  Every table of a scene file is
    checked here, the scene's own and the [sensor] / [blobs] tables the models take."""
    known = list(known)
    for k in data:
        if k not in known:
            raise SceneError(
                f"{file}: unknown key '{where + '.' if where else ''}{k}' "
                f"(expected one of: {', '.join(known)})"
            )


def from_table(cls: type, data: dict | None, where: str, file: str) -> Any:
    """Dataclass ``cls`` from table ``where`` of scene ``file`` (None: every default); a key
    that is not one of its fields raises SceneError naming the file and the key."""
    d = dict(data or {})
    check_keys(d, [f.name for f in dataclasses.fields(cls)], where, file)
    return cls(**d)


def _build(cls: type, data: Any, where: str, file: str) -> Any:
    """Validate ``data`` (a TOML table) against dataclass ``cls``."""
    label = f"{file}: [{where}]" if where else file
    if not isinstance(data, dict):
        raise SceneError(f"{label}: expected a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    known = {f.name: f for f in dataclasses.fields(cls) if f.name != "path"}
    check_keys(data, known, where, file)
    out = {}
    for name, f in known.items():
        key = f"{where}.{name}" if where else name
        at = f"{file}: key '{key}'"
        tp = hints[name]
        if type(None) in typing.get_args(tp):  # `int | None`: None is the default, TOML has no null
            (tp,) = (a for a in typing.get_args(tp) if a is not type(None))
        if name not in data:
            if dataclasses.is_dataclass(tp) and f.default is None:
                out[name] = _build(tp, {}, key, file)  # an optional section
                continue
            if f.default is _REQUIRED and f.default_factory is _REQUIRED:
                raise SceneError(f"{at}: missing ({f.metadata.get('doc') or 'required'})")
            continue
        v = data[name]
        if dataclasses.is_dataclass(tp):
            out[name] = _build(tp, v, key, file)
        elif typing.get_origin(tp) is tuple:
            (inner,) = {a for a in typing.get_args(tp) if a is not Ellipsis}
            n = f.metadata.get("n")
            if dataclasses.is_dataclass(inner):
                if not isinstance(v, list) or not v:
                    raise SceneError(f"{at}: expected one or more tables, got {v!r}")
                out[name] = tuple(
                    _build(inner, item, f"{key}[{i}]", file) for i, item in enumerate(v)
                )
            else:
                if not isinstance(v, list) or (n is not None and len(v) != n):
                    want = f"a list of {n} numbers" if n else "a list"
                    raise SceneError(f"{at}: expected {want}, got {v!r}")
                out[name] = tuple(
                    _scalar(f"{at}[{i}]", x, inner, f.metadata) for i, x in enumerate(v)
                )
        else:
            out[name] = _scalar(at, v, tp, f.metadata)
    return cls(**out)


def _check_captures(s: Scene, file: str) -> None:
    """Explicit [[schedule.capture]] tables: known kind, id pattern of the kind, unique ids,
    q in travel."""
    m, seen = s.manipulator, set()
    for i, c in enumerate(s.schedule.capture):
        at = f"{file}: key 'schedule.capture[{i}]"
        if c.kind not in CAPTURE_KINDS:
            raise SceneError(
                f"{at}.kind': expected {', '.join(CAPTURE_KINDS[:-1])} or {CAPTURE_KINDS[-1]}, "
                f"got {c.kind!r}"
            )
        parts = c.id.split(".")
        want = 3 if c.kind == "phase2" else 2
        if (
            parts[0] != c.kind
            or len(parts) != want
            or not all(p.isdigit() and int(p) > 0 for p in parts[1:])
            or (c.kind == "phase2" and parts[1] not in ("1", "2", "3"))
        ):
            form = "phase2.<leg 1-3>.<k>" if c.kind == "phase2" else f"{c.kind}.<k>"
            raise SceneError(f"{at}.id': expected {form} (k >= 1), got {c.id!r}")
        if c.id in seen:
            raise SceneError(f"{at}.id': expected unique capture ids, got duplicate {c.id!r}")
        seen.add(c.id)
        for j, v in enumerate(c.q_mm):
            if not m.q_min_mm <= v <= m.q_max_mm:
                raise SceneError(
                    f"{at}.q_mm[{j}]': expected within [q_min_mm, q_max_mm] = "
                    f"[{m.q_min_mm:g}, {m.q_max_mm:g}], got {v:g}"
                )


def _cross_checks(s: Scene, file: str) -> None:
    _check_captures(s, file)
    m = s.manipulator
    if not m.q_min_mm < m.q_max_mm:
        raise SceneError(
            f"{file}: key 'manipulator.q_max_mm': expected > q_min_mm ({m.q_min_mm:g}), "
            f"got {m.q_max_mm:g}"
        )
    if not m.q_min_mm <= m.q_home_mm <= m.q_max_mm:
        raise SceneError(
            f"{file}: key 'manipulator.q_home_mm': expected within [q_min_mm, q_max_mm], "
            f"got {m.q_home_mm:g}"
        )
    reach = m.rail_radius_mm - m.q_max_mm - m.platform_radius_mm
    if (
        reach >= m.leg_length_mm
        or m.rail_radius_mm - m.q_min_mm - m.platform_radius_mm >= m.leg_length_mm
    ):
        raise SceneError(
            f"{file}: key 'manipulator.leg_length_mm': expected longer than the horizontal "
            f"reach over the travel, got {m.leg_length_mm:g}"
        )
    names = [c.name for c in s.cameras.camera]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise SceneError(
            f"{file}: key 'cameras.camera.name': expected unique names, got duplicate {dup[0]!r}"
        )
    for i, c in enumerate(s.cameras.camera):
        if math.dist(c.position_mm, c.target_mm) < 1.0:
            raise SceneError(
                f"{file}: key 'cameras.camera[{i}].target_mm': "
                "expected a point away from position_mm"
            )
    for i, (lo, hi) in enumerate(zip(s.wand.volume_min_mm, s.wand.volume_max_mm)):
        if not lo < hi:
            raise SceneError(
                f"{file}: key 'wand.volume_max_mm[{i}]': expected > volume_min_mm[{i}] "
                f"({lo:g}), got {hi:g}"
            )
    lf = s.lframe
    if len(lf.x_arm_markers_mm) + len(lf.y_arm_markers_mm) < 4 or len(lf.y_arm_markers_mm) < 1:
        raise SceneError(
            f"{file}: key 'lframe.y_arm_markers_mm': expected >= 4 L-frame markers in all, "
            f"at least one on the y arm"
        )
    if any(v < 0 for v in lf.x_arm_markers_mm) or any(v <= 0 for v in lf.y_arm_markers_mm):
        raise SceneError(
            f"{file}: key 'lframe.x_arm_markers_mm': expected positions >= 0 (y arm: > 0)"
        )
    if max(lf.x_arm_markers_mm) <= max(lf.y_arm_markers_mm):
        raise SceneError(
            f"{file}: key 'lframe.x_arm_markers_mm': expected the x arm longer than the y arm "
            f"(unequal arms make the L-frame unambiguous)"
        )
    if s.blobs.min_area_px > s.blobs.max_area_px:
        raise SceneError(
            f"{file}: key 'blobs.max_area_px': expected >= min_area_px, got {s.blobs.max_area_px}"
        )


def parse_scene(text: str, file: str = "<scene>") -> Scene:
    """Parse and validate scene TOML text; ``file`` names it in errors."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"{file}: not valid TOML: {e}") from None
    scene = _build(Scene, data, "", file)
    _cross_checks(scene, file)
    return dataclasses.replace(scene, path=file)


def load_scene(path: str | Path) -> Scene:
    """Load and validate a scene file."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise SceneError(f"{p}: cannot read scene file: {e.strerror}") from None
    return parse_scene(text, str(p))
