"""Capture schedules: the commanded actuator values of each static capture.

- Phase I (``phase1.k``): all carriages together over the full travel, from the
  lowest platform elevation (k = 1, q = q_min) to the highest.
- Phase II (``phase2.<l>.k``): session l moves leg l over its allowed travel
  while the other two hold at q_home (mid travel).  The allowed travel is what
  the *design* model says is reachable (the operator plans with the nominal
  model), less ``phase2_margin_mm`` at each end.
- Explicit (``[[schedule.capture]]``, e.g. written by ``prs-mocap plan``): the
  listed calibration captures exactly (kinds phase1, phase2, general), in order,
  and the listed validation captures, if any.
- Validation (``validation.k``): seeded random commanded q, kept when the
  design model reaches them inside the workspace (seed: ``[schedule]
  validation_base_seed``, default the scene seed); or the listed ones.

Schedules hold commanded values only; poses come from the forward kinematics
of whichever geometry (design or as-built) is being simulated.  Units: mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prs_mocap.common.rng import stable_rng
from prs_mocap.rig.geometry import Geometry
from prs_mocap.rig.kinematics import UnreachablePose, forward
from prs_mocap.rig.scene import Scene


@dataclass(frozen=True, eq=False)
class Capture:
    """A static capture: id, kind ('phase1'|'phase2'|'general'|'validation'), session (leg
    for Phase II), q (3,) mm."""

    id: str
    kind: str
    q: np.ndarray
    session: int = 0
    frame: int = 0


def _reachable(geom: Geometry, q) -> bool:
    try:
        forward(geom, q)
    except UnreachablePose:
        return False
    return True


def phase2_travel(
    geom: Geometry, leg: int, margin: float = 0.0, step: float = 0.5
) -> tuple[float, float]:
    """Allowed travel [lo, hi] (mm) of leg (0-based) with the others at q_home, by the given model.

    Walks out from the home position in both directions, warm-starting each
    forward solution from the last, until the travel ends or a workspace or
    singularity limit is hit.
    """
    ends = []
    home = forward(geom, np.full(3, geom.q_home))
    for direction, limit in ((-1.0, geom.q_min), (1.0, geom.q_max)):
        v, pose = geom.q_home, home
        while True:
            nxt = max(limit, v - step) if direction < 0 else min(limit, v + step)
            if nxt == v:
                break
            q = np.full(3, geom.q_home)
            q[leg] = nxt
            try:
                pose = forward(geom, q, initial=pose)
            except UnreachablePose:
                break
            v = nxt
        ends.append(v)
    a, b = ends[0] + margin, ends[1] - margin
    if not a < b:
        raise UnreachablePose(
            f"Phase II session {leg + 1}: no travel left for leg {leg + 1} "
            f"(allowed [{ends[0]:g}, {ends[1]:g}] mm, margin {margin:g} mm)"
        )
    return float(a), float(b)


def phase1(scene: Scene, design: Geometry) -> list[Capture]:
    n = scene.schedule.phase1_captures
    return [
        Capture(f"phase1.{k + 1}", "phase1", np.full(3, v))
        for k, v in enumerate(np.linspace(design.q_min, design.q_max, n))
    ]


def phase2(scene: Scene, design: Geometry) -> list[Capture]:
    n = scene.schedule.phase2_captures
    out = []
    for leg in range(3):
        lo, hi = phase2_travel(design, leg, scene.schedule.phase2_margin_mm)
        for k, v in enumerate(np.linspace(lo, hi, n)):
            q = np.full(3, design.q_home)
            q[leg] = v
            out.append(Capture(f"phase2.{leg + 1}.{k + 1}", "phase2", q, session=leg + 1))
    return out


def validation(scene: Scene, design: Geometry, max_draws: int = 100000) -> list[Capture]:
    """The drawn validation poses: seeded (``[schedule] validation_base_seed``, default the
    scene seed) commanded q the design model reaches inside its margins."""
    base = scene.schedule.validation_base_seed
    rng = stable_rng(scene.seed if base is None else base, "validation")
    out = []
    for _ in range(max_draws):
        if len(out) == scene.schedule.validation_captures:
            break
        q = rng.uniform(design.q_min, design.q_max, 3)
        if _reachable(design, q):
            out.append(Capture(f"validation.{len(out) + 1}", "validation", q))
    return out


def explicit(scene: Scene, design: Geometry) -> list[Capture]:
    """The scene's [[schedule.capture]] list; each q must be reachable by the design model
    inside the workspace and singularity margins (the operator plans with the nominal model)."""
    out = []
    for c in scene.schedule.capture:
        q = np.asarray(c.q_mm, float)
        try:
            forward(design, q)
        except UnreachablePose as e:
            raise UnreachablePose(f"{scene.path}: [[schedule.capture]] {c.id}: {e}") from None
        session = int(c.id.split(".")[1]) if c.kind == "phase2" else 0
        out.append(Capture(c.id, c.kind, q, session=session))
    return out


def manipulator_captures(scene: Scene, design: Geometry) -> list[Capture]:
    """Phase I, Phase II (or the explicit [[schedule.capture]] list) and validation captures
    (the drawn ones, or the list's when it has any), numbered by animation frame (1-based)."""
    if scene.schedule.capture:
        listed = explicit(scene, design)
        plan = [c for c in listed if c.kind != "validation"]
        val = [c for c in listed if c.kind == "validation"] or validation(scene, design)
    else:
        plan = phase1(scene, design) + phase2(scene, design)
        val = validation(scene, design)
    caps = plan + val
    return [Capture(c.id, c.kind, c.q, c.session, frame=k + 1) for k, c in enumerate(caps)]
