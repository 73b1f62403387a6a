"""Capture-plan checks: refuse a plan the calibration cannot use, with a clear message.

A plan is degenerate when
- Phase I has fewer than three captures, or a Phase II session (leg l) has
  fewer than three (the paper's n >= 3: two chords are needed for one cross
  product, eq. 4),
- a leg did not move where it must (all legs in Phase I, leg l in session l),
  judged from the commanded q and from the observed carriage markers,
- a body (platform, leg<i>, carriage<i>) has no markers in a capture that
  needs it.
Every message names the capture, leg or body.  Units: mm.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from prs_mocap.common.errors import MocapError
from prs_mocap.rig.schedules import Capture

from prs_mocap.calibration.observations import Observations

MIN_CAPTURES = 3
MIN_TRAVEL_MM = 1.0  # a "moving" leg must travel at least this much
BODIES = ("platform",) + tuple(f"{b}{i}" for i in (1, 2, 3) for b in ("leg", "carriage"))


class PlanError(MocapError, ValueError):
    """The capture plan or the observations cannot identify the parameters."""


@dataclass(frozen=True)
class Plan:
    """The calibration captures, sorted: Phase I by index k, Phase II per session (1..3) by k,
    then the general captures (any commanded q, e.g. planned by `prs-mocap plan`; used by the
    ML and geometric fits, not by the paper's method)."""

    phase1: list[Capture]
    phase2: dict[int, list[Capture]]
    validation: list[Capture]
    general: list[Capture] = field(default_factory=list)

    @property
    def calibration_captures(self) -> list[Capture]:
        return self.phase1 + [c for l in (1, 2, 3) for c in self.phase2[l]] + self.general


def _index(c: Capture) -> int:
    return int(c.id.rsplit(".", 1)[1])


def split_schedule(schedule: list[Capture]) -> Plan:
    p1 = sorted((c for c in schedule if c.kind == "phase1"), key=_index)
    p2 = {
        l: sorted((c for c in schedule if c.kind == "phase2" and c.session == l), key=_index)
        for l in (1, 2, 3)
    }
    val = [c for c in schedule if c.kind == "validation"]
    gen = sorted((c for c in schedule if c.kind == "general"), key=_index)
    return Plan(p1, p2, val, gen)


def check_plan(
    schedule: list[Capture],
    obs: Observations,
    min_markers: dict[str, int] | None = None,
    phases: bool = True,
) -> Plan:
    """Validate the schedule against the observations; return the sorted plan or raise PlanError.

    ``min_markers``: least number of markers per body kind needed in every
    calibration capture (default 1 on carriages and legs, 1 on the platform;
    the rigid-fit estimators ask for 3 on legs and the platform).  ``phases``
    False: the plan need not have Phase I / II (the ML fit of a general plan).
    """
    need = {"platform": 1, "leg": 1, "carriage": 1}
    need.update(min_markers or {})
    plan = split_schedule(schedule)
    if not phases:
        if len(plan.calibration_captures) < MIN_CAPTURES:
            raise PlanError(
                f"the plan needs at least {MIN_CAPTURES} calibration captures, "
                f"got {len(plan.calibration_captures)}"
            )
        _check_markers(plan, obs, need)
        return plan
    if len(plan.phase1) < MIN_CAPTURES:
        got = ", ".join(c.id for c in plan.phase1) or "none"
        raise PlanError(
            f"Phase I needs at least {MIN_CAPTURES} captures, got {len(plan.phase1)} ({got})"
        )
    for l in (1, 2, 3):
        s = plan.phase2[l]
        if len(s) < MIN_CAPTURES:
            got = ", ".join(c.id for c in s) or "none"
            raise PlanError(
                f"Phase II session {l} (leg {l} moving) needs at least {MIN_CAPTURES} "
                f"captures, got {len(s)} ({got})"
            )
    _check_markers(plan, obs, need)
    # legs that must move: commanded and observed
    q1 = np.array([c.q for c in plan.phase1])
    for i in range(3):
        if np.ptp(q1[:, i]) < MIN_TRAVEL_MM:
            raise PlanError(
                f"Phase I: leg {i + 1} did not move (commanded q{i + 1} range "
                f"{np.ptp(q1[:, i]):.3g} mm over {', '.join(c.id for c in plan.phase1)})"
            )
        _check_observed_travel(obs, plan.phase1, i, "Phase I")
    for l in (1, 2, 3):
        ql = np.array([c.q for c in plan.phase2[l]])
        if np.ptp(ql[:, l - 1]) < MIN_TRAVEL_MM:
            raise PlanError(
                f"Phase II session {l}: leg {l} did not move (commanded q{l} range "
                f"{np.ptp(ql[:, l - 1]):.3g} mm)"
            )
        _check_observed_travel(obs, plan.phase2[l], l - 1, f"Phase II session {l}")
    return plan


def _check_markers(plan: Plan, obs: Observations, need: dict[str, int]) -> None:
    for c in plan.calibration_captures:
        if c.id not in obs.markers:
            raise PlanError(f"capture {c.id}: no marker observations")
        for body in BODIES:
            kind = body.rstrip("123")
            n = len(obs.labels(c.id, body))
            if n < need[kind]:
                raise PlanError(
                    f"capture {c.id}: body '{body}' has {n} observed markers, "
                    f"needs at least {need[kind]}"
                )


def _check_observed_travel(obs: Observations, caps: list[Capture], i: int, where: str) -> None:
    body = f"carriage{i + 1}"
    cents = np.array([obs.body_points(c.id, body).mean(axis=0) for c in caps])
    travel = float(np.linalg.norm(cents - cents[0], axis=1).max())
    if travel < MIN_TRAVEL_MM:
        raise PlanError(
            f"{where}: leg {i + 1} did not move (its carriage markers moved "
            f"{travel:.3g} mm over {', '.join(c.id for c in caps)})"
        )
