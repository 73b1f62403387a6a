"""The design as its user knows it: RUN/design.toml and RUN/plan.json (docs/architecture.md).

A user of a real lab has a drawing of the manipulator, the marker layout they
meant to glue, the nominal cameras (lens, image size, roughly where they
hang), the sensor, the wand and L-frame specifications, and the commanded
joint values of each capture.  :class:`Design` holds exactly that and nothing
that could rebuild the as-built truth: no tolerance draws, no truth seed.

- ``design.toml``: the scene's user-known sections (manipulator, bodies,
  markers with their designed positions as ``[[markers.marker]]`` tables,
  schedule, nominal cameras, sensor, blobs, wand, L-frame layout) and
  ``noise_seed``, which seeds the synthetic sensor noise of each frame (what a
  real camera would add by itself; it is derived from the scene seed by a hash,
  so it cannot rebuild the build).
- ``plan.json``: ``{"version": 1, "captures": [{"id", "kind", "session",
  "frame", "q_mm"}]}`` in capture order.

The render side writes both (``write_design``); the analysis side reads them
(``load_design``) and never imports the as-built model (rig/as_built.py).
Units: mm and degrees as the keys say; world frame = the L-frame's.
"""

from __future__ import annotations

import dataclasses
import json
import math
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from prs_mocap.common.io import tomllib
from prs_mocap.common.rundir import RunDir

from prs_mocap.rig.geometry import Geometry, design_geometry
from prs_mocap.rig.markers import MarkerSet, marker_set
from prs_mocap.rig.scene import Scene, SceneError, parse_scene
from prs_mocap.rig.schedules import Capture, manipulator_captures

PLAN_VERSION = 1
MASK_CAPTURE = "mask"  # the masking capture: manipulator at home, no markers in the volume

# the keys of each section that a user knows; everything else (tolerances,
# placement draws, seeds, render settings) stays on the render side
_USER_KEYS: dict[str, tuple[str, ...] | None] = {
    "manipulator": None,  # None: every key of the section
    "bodies": None,
    # placement_mm is the gluing spec (a sigma the user works to), not the draws
    "markers": (
        "diameter_mm",
        "stem_length_mm",
        "platform",
        "leg",
        "carriage",
        "rail",
        "placement_mm",
    ),
    "schedule": None,
    "sensor": None,
    "blobs": None,
    "wand": (
        "length_mm",
        "frames",
        "volume_min_mm",
        "volume_max_mm",
        "marker_diameter_mm",
        "rod_diameter_mm",
    ),
    "lframe": (
        "x_arm_markers_mm",
        "y_arm_markers_mm",
        "marker_height_mm",
        "marker_diameter_mm",
        "bar_width_mm",
        "bar_height_mm",
        "frames",
    ),  # frames: how long the user recorded it
}
_CAMERA_KEYS = (
    "width",
    "height",
    "pixel_um",
    "radial_terms",
)  # radial_terms: the user's lens-model choice
_CAMERA_SPEC_KEYS = ("name", "position_mm", "target_mm", "lens_mm", "shift_x", "shift_y")


class DesignError(SceneError):
    """A design.toml or plan.json that cannot be used; the message names the file."""


@dataclass(frozen=True, eq=False)
class Design:
    """What the analysis side knows.

    scene: the user's scene (nominal sections, zero tolerances; ``seed`` is the
    sensor-noise seed, not the truth seed); geometry: the manipulator as drawn;
    markers: the marker layout as designed (body frames, mm); captures: the
    plan (commanded q, mm).
    """

    scene: Scene
    geometry: Geometry
    markers: MarkerSet
    captures: tuple[Capture, ...]

    @classmethod
    def from_scene(cls, scene: Scene) -> "Design":
        """The design part of a scene (what its user drew and planned)."""
        geom = design_geometry(scene)
        return cls(scene, geom, marker_set(scene, geom), tuple(manipulator_captures(scene, geom)))

    def capture(self, cid: str) -> Capture:
        for c in self.captures:
            if c.id == cid:
                return c
        raise DesignError(
            f"unknown capture '{cid}' (the plan has: {', '.join(c.id for c in self.captures)})"
        )

    def templates(self) -> dict[str, dict[str, np.ndarray]]:
        """{body: {label: designed position in the body frame (mm)}}: labelling templates."""
        return {
            b: {k: np.asarray(v) for k, v in t.items()} for b, t in self.markers.templates().items()
        }


def noise_seed(scene: Scene) -> int:
    """Seed of the synthetic sensor noise: a one-way hash of the scene seed."""
    return zlib.crc32(f"sensor-noise:{scene.name}:{scene.seed}".encode())


# ------------------------------------------------------------------ writing


def _section(obj: Any, keys: tuple[str, ...] | None) -> dict:
    d = dataclasses.asdict(obj)
    return {k: d[k] for k in (keys if keys is not None else d)}


def design_dict(scene: Scene, markers: MarkerSet) -> dict:
    """The user-known content of ``scene`` as TOML-ready data (see module docstring)."""
    out: dict[str, Any] = {"name": scene.name, "noise_seed": noise_seed(scene)}
    for sec, keys in _USER_KEYS.items():
        out[sec] = _section(getattr(scene, sec), keys)
    out["markers"]["marker"] = [
        {
            "label": lab,
            "body": body,
            "position_mm": [float(x) for x in p],
            "normal": [float(x) for x in n],
        }
        for lab, body, p, n in zip(markers.labels, markers.bodies, markers.local, markers.normals)
    ]
    cams = _section(scene.cameras, _CAMERA_KEYS)
    cams["camera"] = [_section(c, _CAMERA_SPEC_KEYS) for c in scene.cameras.camera]
    out["cameras"] = cams
    return out


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"cannot write {v!r} to TOML")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dump_toml(data: dict, header: str = "") -> str:
    """TOML text of nested dicts (tables), lists of dicts (arrays of tables) and scalars/lists."""
    lines = [header.rstrip("\n")] if header else []

    def table(d: dict, prefix: str) -> None:
        subs = []
        for k, v in d.items():
            if isinstance(v, dict) or (
                isinstance(v, (list, tuple)) and v and all(isinstance(x, dict) for x in v)
            ):
                subs.append((k, v))
            elif v is not None and not (isinstance(v, (list, tuple)) and not v):
                # an empty list is left out: an empty array of tables is no tables (the default)
                lines.append(f"{k} = {_toml_value(v)}")
        for k, v in subs:
            name = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict):
                lines.extend(["", f"[{name}]"])
                table(v, name)
            else:
                for item in v:
                    lines.extend(["", f"[[{name}]]"])
                    table(item, name)

    table(data, "")
    return "\n".join(lines) + "\n"


def plan_dict(captures: list[Capture] | tuple[Capture, ...]) -> dict:
    """plan.json content: the captures with their commanded q (mm), in capture order."""
    return {
        "version": PLAN_VERSION,
        "captures": [
            {
                "id": c.id,
                "kind": c.kind,
                "session": int(c.session),
                "frame": int(c.frame),
                "q_mm": [float(x) for x in c.q],
            }
            for c in captures
        ],
    }


def design_files(scene: Scene, markers: MarkerSet, captures) -> tuple[str, str]:
    """(design.toml text, plan.json text) of a scene whose markers are designed as ``markers``."""
    toml = dump_toml(
        design_dict(scene, markers),
        f"# The design of scene '{scene.name}' as its user knows it "
        "(written by prs-mocap render):\n"
        "# nominal geometry, nominal cameras, markers as designed; no tolerances, no truth seed.",
    )
    return toml, json.dumps(plan_dict(captures), indent=1) + "\n"


# ------------------------------------------------------------------ reading


def _need(d: dict, key: str, where: str) -> Any:
    if key not in d:
        raise DesignError(f"{where}: missing key '{key}'")
    return d[key]


def parse_design(text: str, file: str = "<design>") -> tuple[Scene, MarkerSet]:
    """The user's scene (seed = noise_seed) and designed marker set of design.toml text."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise DesignError(f"{file}: not valid TOML: {e}") from None
    seed = _need(data, "noise_seed", file)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise DesignError(f"{file}: key 'noise_seed': expected an integer >= 0, got {seed!r}")
    mk = dict(data.get("markers", {}))
    rows = mk.pop("marker", [])
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        raise DesignError(f"{file}: key 'markers.marker': expected [[markers.marker]] tables")
    body = {k: v for k, v in data.items() if k not in ("noise_seed", "markers")}
    body.update(seed=seed, markers=mk)
    scene = parse_scene(dump_toml(body), file)
    labels, bodies, local, normals = [], [], [], []
    for i, r in enumerate(rows):
        at = f"{file}: [[markers.marker]] {i + 1}"
        lab, b = _need(r, "label", at), _need(r, "body", at)
        p, n = (
            np.asarray(_need(r, "position_mm", at), float),
            np.asarray(_need(r, "normal", at), float),
        )
        if (
            p.shape != (3,)
            or n.shape != (3,)
            or not (np.isfinite(p).all() and np.isfinite(n).all())
        ):
            raise DesignError(f"{at} ('{lab}'): position_mm and normal must be 3 finite numbers")
        if lab in labels:
            raise DesignError(f"{at}: duplicate marker label '{lab}'")
        labels.append(str(lab))
        bodies.append(str(b))
        local.append(p)
        normals.append(n)
    ms = MarkerSet(
        tuple(labels),
        tuple(bodies),
        np.array(local).reshape(-1, 3),
        np.array(normals).reshape(-1, 3),
    )
    return scene, ms


def parse_plan(text: str, file: str = "<plan>") -> tuple[Capture, ...]:
    """The captures of plan.json text, with their commanded q (mm)."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise DesignError(f"{file}: not valid JSON ({e})") from None
    if not isinstance(data, dict) or data.get("version") != PLAN_VERSION:
        raise DesignError(
            f"{file}: expected a plan of version {PLAN_VERSION} "
            f"({{\"version\": 1, \"captures\": [...]}})"
        )
    rows = _need(data, "captures", file)
    out, seen = [], set()
    for i, r in enumerate(rows):
        at = f"{file}: captures[{i}]"
        if not isinstance(r, dict):
            raise DesignError(f"{at}: expected an object")
        cid, kind = str(_need(r, "id", at)), str(_need(r, "kind", at))
        q = np.asarray(_need(r, "q_mm", at), float)
        if q.shape != (3,) or not np.isfinite(q).all():
            raise DesignError(f"{at} ('{cid}'): q_mm must be 3 finite numbers, got {r['q_mm']!r}")
        if cid in seen:
            raise DesignError(f"{at}: duplicate capture id '{cid}'")
        seen.add(cid)
        out.append(
            Capture(cid, kind, q, int(r.get("session", 0)), frame=int(r.get("frame", i + 1)))
        )
    return tuple(out)


def _read(path: Path, what: str) -> str:
    try:
        return path.read_text()
    except FileNotFoundError:
        raise DesignError(f"{path}: {what} not found") from None
    except OSError as e:
        raise DesignError(f"{path}: cannot read {what}: {e.strerror}") from None


def load_design(design_path: str | Path, plan_path: str | Path) -> Design:
    """The analysis side's whole knowledge: design.toml plus plan.json."""
    dp, pp = Path(design_path), Path(plan_path)
    scene, ms = parse_design(_read(dp, "design file"), str(dp))
    return Design(scene, design_geometry(scene), ms, parse_plan(_read(pp, "plan file"), str(pp)))


def load_run_design(run: str | Path) -> Design:
    """RUN/design.toml and RUN/plan.json."""
    run = Path(run)
    rd = RunDir(run)
    return load_design(rd.design_toml, rd.plan_json)
