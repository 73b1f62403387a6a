"""Reach over the spec: the share of builds, drawn from a scene's tolerances, whose
as-built manipulator reaches every pose of the plan within the scene's workspace and
singularity margins (kinematics only: no render, no camera).

The plan is the scene's own (the masking capture, the calibration captures and the
validation poses of the scene's seed): the one a lab would run on every build.  Build k
is the manipulator that draw k of `prs-mocap study` builds: the tolerances drawn with
the seed replaced by seed + k (studies/study.py).  A pose is reached when the as-built
forward kinematics from the commanded q finds the assembled branch inside the limits,
exactly as the render side solves it (lab/jobs.py ``Lab.transforms``).

Units: mm, deg.
"""

from __future__ import annotations

from collections import Counter
import dataclasses as dc
import itertools
from dataclasses import dataclass, field, replace

import numpy as np

from prs_mocap.common.stats import wilson
from prs_mocap.common.workers import map_in_workers
from prs_mocap.rig.as_built import as_built_geometry
from prs_mocap.rig.geometry import design_geometry
from prs_mocap.rig.kinematics import UnreachablePose, forward
from prs_mocap.rig.scene import Scene
from prs_mocap.rig.schedules import Capture, manipulator_captures

DEFAULT_BUILDS = 1000


@dataclass
class PoseFailures:
    """The builds that miss one capture of the plan.

    capture: capture id; q_mm: its commanded q; builds: how many builds miss it;
    reasons: {limit hit (UnreachablePose.REASONS): builds}; build_ids: the first
    MAX_IDS of them (build k = study draw k); example: the first one's message."""

    MAX_IDS = 20

    capture: str
    q_mm: list[float]
    builds: int = 0
    reasons: Counter = field(default_factory=Counter)
    build_ids: list[int] = field(default_factory=list)
    example: str = ""

    def add(self, k: int, e: UnreachablePose) -> None:
        self.builds += 1
        self.reasons[e.reason] += 1
        if len(self.build_ids) < self.MAX_IDS:
            self.build_ids.append(k)

    def to_dict(self) -> dict:
        return {
            "capture": self.capture,
            "q_mm": self.q_mm,
            "builds": self.builds,
            "reasons": dict(self.reasons),
            "build_ids": self.build_ids,
            "example": self.example,
        }


@dataclass(frozen=True)
class Reach:
    """Share of builds that reach every pose of the plan, with its 95 % Wilson interval.

    failing: per capture that some build misses, most missed first."""

    builds: int
    reached: int
    lower95: float
    upper95: float
    failing: tuple[PoseFailures, ...]

    @property
    def share(self) -> float:
        return self.reached / self.builds

    def to_dict(self) -> dict:
        return {
            "builds": self.builds,
            "reached": self.reached,
            "share": self.share,
            "lower95": self.lower95,
            "upper95": self.upper95,
            "failing": [f.to_dict() for f in self.failing],
        }


def build_scene(scene: Scene, k: int) -> Scene:
    """Build k of the spec: the scene with seed + k, as draw k of a study."""
    return replace(scene, seed=scene.seed + k)


def plan_captures(scene: Scene) -> list[Capture]:
    """Every capture the render side poses: the masking capture at home, the
    calibration plan (Phase I-II or the explicit list) and the validation poses."""
    design = design_geometry(scene)
    return [
        Capture("mask", "mask", np.full(3, design.q_home)),
        *manipulator_captures(scene, design),
    ]


def missed_captures(
    scene: Scene, captures: list[Capture] | None = None
) -> list[tuple[Capture, UnreachablePose]]:
    """The captures (default: the scene's whole plan) that the scene's as-built
    manipulator does not reach, each with the error the forward kinematics raised."""
    built = as_built_geometry(scene)
    if captures is None:
        captures = plan_captures(scene)
    out = []
    for c in captures:
        try:
            forward(built, c.q)
        except UnreachablePose as e:
            out.append((c, e))
    return out


_WORKER: dict = {}


def _init_worker(scene: Scene, captures: list[Capture]):
    _WORKER.update(scene=scene, captures=captures)


def _missed_by_build(k: int) -> list[tuple[Capture, UnreachablePose]]:
    """Build k's missed captures (a worker's item: the scene and plan are the worker's state)."""
    return missed_captures(build_scene(_WORKER["scene"], k), _WORKER["captures"])


def reach_over_spec(
    scene: Scene, builds: int = DEFAULT_BUILDS, captures: list[Capture] | None = None
) -> Reach:
    """Count, over builds 0..builds-1, those that reach every capture of the plan.

    ``captures``: the plan (default: the scene's, ``plan_captures``).  Builds are
    spread over the machine's cores; the count does not depend on how.
    """
    if builds < 1:
        raise ValueError(f"builds must be >= 1, got {builds}")
    fails: dict[str, PoseFailures] = {}
    reached = 0
    state = (scene, plan_captures(scene) if captures is None else captures)
    if not any(dc.astuple(scene.tolerances)):
        # no tolerances: every build is the design, so one solve stands for all of them
        per_build = itertools.repeat(missed_captures(scene, state[1]), builds)
    else:
        _init_worker(*state)
        per_build = map_in_workers(
            _missed_by_build,
            list(range(builds)),
            min_items=50,
            initializer=_init_worker,
            initargs=state,
        )
    for k, missed in enumerate(per_build):
        reached += not missed
        for c, e in missed:
            f = fails.setdefault(
                c.id, PoseFailures(c.id, np.round(c.q, 6).tolist(), example=str(e))
            )
            f.add(k, e)
    lo, hi = wilson(reached, builds)
    order = sorted(fails.values(), key=lambda f: (-f.builds, f.capture))
    return Reach(builds, reached, lo, hi, tuple(order))


@dataclass(frozen=True)
class Proposal:
    """The nearest pose to a missed capture that every counted build reaches.

    q_mm: the proposed commanded q, on the line from the missed q towards the home
    pose (for a Phase II capture that moves only its leg, for Phase I all legs
    together: the paper's rule); shift_mm: how far (max over the actuators);
    phase2_margin_mm: for a Phase II end of the paper's schedule, the
    ``[schedule] phase2_margin_mm`` that puts the end there (None otherwise)."""

    capture: str
    q_mm: list[float]
    shift_mm: float
    phase2_margin_mm: float | None = None

    def to_dict(self) -> dict:
        return {
            "capture": self.capture,
            "q_mm": self.q_mm,
            "shift_mm": self.shift_mm,
            "phase2_margin_mm": self.phase2_margin_mm,
        }


def _all_reach(builts: list, q: np.ndarray) -> bool:
    for g in builts:
        try:
            forward(g, q)
        except UnreachablePose:
            return False
    return True


def propose(
    scene: Scene, reach: Reach, step_mm: float = 0.5, captures: list[Capture] | None = None
) -> list[Proposal]:
    """For each capture some build misses, the nearest pose on its line towards home
    that all reach.builds builds reach (step_mm apart; the builds that missed it are
    tried first).  A capture with no such pose on the line is left out.
    ``captures``: the plan reach counted (default: the scene's, ``plan_captures``)."""
    design = design_geometry(scene)
    home = np.full(3, design.q_home)
    plan = {c.id: c for c in (plan_captures(scene) if captures is None else captures)}
    builts = [as_built_geometry(build_scene(scene, k)) for k in range(reach.builds)]
    out = []
    for f in reach.failing:
        c = plan[f.capture]
        missed = set(f.build_ids)
        order = [builts[k] for k in f.build_ids] + [
            g for k, g in enumerate(builts) if k not in missed
        ]
        d = home - c.q
        span = float(np.abs(d).max())
        for t in np.arange(step_mm, span + 1e-9, step_mm):
            q = c.q + d * (t / span)
            if _all_reach(order, q):
                margin = None
                ends = (".1", f".{scene.schedule.phase2_captures}")
                if c.kind == "phase2" and not scene.schedule.capture and c.id.endswith(ends):
                    margin = scene.schedule.phase2_margin_mm + float(t)
                out.append(Proposal(c.id, np.round(q, 4).tolist(), float(t), margin))
                break
    return out


# what `prs-mocap plan --targets` designs for: at least this share of the builds reaches
# every pose, with the lower end of its 95 % interval at least LOWER95_TARGET
SHARE_TARGET = 0.995
LOWER95_TARGET = 0.99


def min_target_builds() -> int:
    """The fewest builds whose count can show the target: all of them reaching gives a
    lower 95 % bound of LOWER95_TARGET (381 for 99 %)."""
    n = 1
    while wilson(n, n)[0] < LOWER95_TARGET:
        n += 1
    return n


def meets_reach_target(r: Reach) -> bool:
    """At least SHARE_TARGET of the builds reach the plan, lower 95 % bound >= LOWER95_TARGET."""
    return r.share >= SHARE_TARGET and r.lower95 >= LOWER95_TARGET


@dataclass(frozen=True)
class RepairedPlan:
    """A plan after ``repair_plan``: its captures and their reach, the moves made, and the
    reach of the plan as it came."""

    captures: list[Capture]
    reach: Reach
    moved: list[Proposal]
    first: Reach


def repair_plan(
    scene: Scene, captures: list[Capture], builds: int = DEFAULT_BUILDS
) -> RepairedPlan:
    """The plan with every capture some build misses moved to its nearest pose towards
    home that all ``builds`` builds reach (``propose``).  A capture with no such pose
    stays, and the reach returned counts it."""
    reach = first = reach_over_spec(scene, builds, captures)
    moved: list[Proposal] = []
    while reach.failing:
        props = propose(scene, reach, captures=captures)
        if not props:
            break
        to = {p.capture: np.array(p.q_mm) for p in props}
        captures = [replace(c, q=to[c.id]) if c.id in to else c for c in captures]
        moved += props
        reach = reach_over_spec(scene, builds, captures)
    return RepairedPlan(captures, reach, moved, first)


def format_proposals(
    props: list[Proposal], builds: int, head: str = "nearest poses"
) -> str:
    """Plain-text list of the proposed (or, with ``head``, moved) poses (`prs-mocap plan`)."""
    if not props:
        return ""
    lines = [f"{head} all {builds} builds reach (towards home):"]
    for p in props:
        rule = (
            f"; the paper's rule with [schedule] phase2_margin_mm = {p.phase2_margin_mm:g}"
            if p.phase2_margin_mm is not None
            else ""
        )
        lines.append(f"  {p.capture:14s} q = {p.q_mm} mm ({p.shift_mm:g} mm in){rule}")
    return "\n".join(lines)


def format_reach(r: Reach) -> str:
    """Plain-text summary of a Reach (the `prs-mocap plan` section)."""
    lines = [
        f"reach over the spec: {r.reached}/{r.builds} builds reach every pose of the plan "
        f"({100 * r.share:.1f} %, 95 % interval {100 * r.lower95:.1f}-{100 * r.upper95:.1f} %)"
    ]
    for f in r.failing:
        why = ", ".join(f"{n} {k}" for k, n in f.reasons.most_common())
        lines.append(
            f"  {f.capture:14s} missed by {f.builds:4d} builds ({why}); "
            f"q = {[round(v, 3) for v in f.q_mm]} mm"
        )
    return "\n".join(lines)
