"""The gait state machine: WALK -> APPROACH -> CROSS_AFFECTED -> CROSS_ABLED -> WALK, plus TURN and STOP.

It runs once before every step on ``StepFacts`` (what the controller found out: faults, the step
query's health, the obstacle, the planner's verdict) and fires the first row of ``TRANSITIONS`` that
applies, repeating until none does (WALK can become APPROACH and then CROSS_AFFECTED before one
step). Every transition is logged with its reason. The joint-fault row comes first, then the rows that
judge where a crossing step landed (a crossing step that fell short latches whatever else is wrong
at the same time), then the fault and perception rows, which hold for every phase: no crossing state
is entered on a missing, stale, re-used or untrustworthy query; the crossing rows check the query's
health once more themselves.
"""

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum

from .planner import ApproachStep

_log = logging.getLogger("exocross.control")


class GaitPhase(IntEnum):
    """What the exoskeleton is doing."""

    NONE = 0
    WALK = 1
    """Nominal steps, no obstacle within the approach distance."""
    APPROACH = 2
    """Steps planned to reach the crossing window before a crossable obstacle."""
    CROSS_AFFECTED = 3
    """The affected leg steps over."""
    CROSS_ABLED = 4
    """The abled leg steps over (the user drives; the exoskeleton assists or monitors)."""
    TURN = 5
    """No forward step: the obstacle is not crossable or there is no free ground beyond it."""
    STOP = 6
    """No step: faults, missing or untrustworthy perception, or no safe step left."""


@dataclass(frozen=True, kw_only=True)
class StepFacts:
    """What is known before a step; the state machine's only input."""

    t: float
    """Time [s, the exoskeleton's clock]."""
    joint_fault: str | None = None
    """A joint fault (SDK report, rate or angle out of range), None when healthy."""
    imu_fault: str | None = None
    """An IMU fault, None when healthy."""
    query_missing: bool = False
    """No step query was given."""
    stale: bool = False
    """The query's newest frame is older than ``planner.max_perception_age_s``."""
    query_reused: bool = False
    """The query's ``t`` is not newer than that of the query the last step was planned on."""
    frame_after_step: bool = True
    """The query's newest frame was taken after the last heel strike (a crossing step needs one)."""
    ground: bool = True
    """The newest frame found the ground."""
    trustworthy: bool = True
    """``StepQuery.trustworthy``."""
    untrustworthy_reasons: tuple[str, ...] = ()
    """``StepQuery.reasons``."""
    obstacle_ahead: bool = False
    """An obstacle in the path, not yet crossed, within ``planner.approach_distance_m``."""
    obstacle_measured: bool = True
    """That obstacle's extent and height were measured. Unmeasured, only an approach step on its footprint
    (``approach`` "step") may be taken."""
    crossable: bool = True
    """Perception and the crossing plan (eq. 2's length rule, clearance, joint limits) both allow it."""
    crossable_reason: str = ""
    """Why not, when not crossable."""
    crossable_verdict: bool = True
    """``crossable`` is a verdict on the obstacle seen whole (its far side seen), not an approach on
    its depth so far, a lower bound."""
    landing_free: bool = True
    """The ground beyond the obstacle is free for the landing foot."""
    free_ground: bool = True
    """With no obstacle ahead: perception's ``free_length_m`` leaves room for at least the shortest step."""
    obstacle_lost: bool = False
    """The track of the obstacle being approached vanished from the query (neither crossed nor behind
    the trailing heel: then it would still be listed)."""
    crossable_confirmed: bool = False
    """In TURN: the obstacle ahead was crossable (a verdict), measured and with free landing ground on
    ``planner.turn_release_queries`` fresh, trustworthy queries in a row."""
    approach: ApproachStep | None = None
    """The planner's verdict for this step (APPROACH), None without an obstacle."""
    straddling: bool = False
    """The affected leg is over the obstacle and the abled leg not yet."""
    latched: bool = False
    """An earlier stop needs a person (``GaitController.reset``): a joint fault, a crossing step that
    fell short, or an obstacle lost while approaching."""
    landed_beyond: bool = False
    """The crossing step just finished landed its heel beyond the obstacle."""

    @property
    def perception_ok(self) -> bool:
        """A fresh, new, trustworthy query with ground."""
        return (not self.query_missing and not self.stale and not self.query_reused and self.ground
                and self.trustworthy)

    @property
    def unmeasured_stop(self) -> bool:
        """An unmeasured obstacle ahead with no approach step on its footprint before it: a stop."""
        return self.obstacle_ahead and not self.obstacle_measured and not (
            self.approach is not None and self.approach.action == "step")

    @property
    def stop_cleared(self) -> bool:
        """Nothing that caused a stop applies any more: no fault, no latch, good perception, and nothing
        that would stop the next step again (an unmeasured obstacle with no approach step before it, the
        toe already inside the buffer, a crossing due on a frame older than the last heel strike, no free
        ground ahead)."""
        action = None if self.approach is None else self.approach.action
        blocked = (self.unmeasured_stop
                   or (self.obstacle_ahead and (action == "stop" or (action == "cross" and not self.frame_after_step)))
                   or (not self.obstacle_ahead and not self.free_ground))
        return (self.joint_fault is None and self.imu_fault is None and not self.latched and self.perception_ok
                and not blocked)


@dataclass(frozen=True)
class Transition:
    """One row of the table: from any of ``sources`` to ``target`` when ``guard`` holds."""

    sources: frozenset
    target: GaitPhase
    reason: str
    guard: Callable[[StepFacts], bool]
    detail: Callable[[StepFacts], str] = lambda facts: ""
    latches: bool = False
    """The stop it enters needs a person: only ``GaitController.reset`` ends it."""


@dataclass(frozen=True)
class TransitionRecord:
    """A logged transition."""

    t: float
    source: GaitPhase
    target: GaitPhase
    reason: str
    latches: bool = False


_P = GaitPhase
_MOVING = frozenset({_P.WALK, _P.APPROACH, _P.CROSS_AFFECTED, _P.CROSS_ABLED, _P.TURN})
_ENDS_CHAIN = frozenset({_P.CROSS_AFFECTED, _P.CROSS_ABLED, _P.STOP})


def _approach(action: str) -> Callable[[StepFacts], bool]:
    return lambda f: f.approach is not None and f.approach.action == action


TRANSITIONS: tuple[Transition, ...] = (
    Transition(_MOVING, _P.STOP, "joint fault", lambda f: f.joint_fault is not None, lambda f: f.joint_fault,
               latches=True),
    # A crossing step that fell short is judged before any refusal: a stale query or an IMU glitch at
    # the same time must not turn it into a stop that resumes on its own with a foot on the obstacle.
    Transition(frozenset({_P.CROSS_AFFECTED}), _P.STOP, "affected leg did not land beyond the obstacle",
               lambda f: not f.landed_beyond, latches=True),
    Transition(frozenset({_P.CROSS_ABLED}), _P.STOP, "abled leg did not land beyond the obstacle",
               lambda f: not f.landed_beyond, latches=True),
    Transition(_MOVING, _P.STOP, "IMU fault", lambda f: f.imu_fault is not None, lambda f: f.imu_fault),
    Transition(_MOVING, _P.STOP, "no step query", lambda f: f.query_missing),
    Transition(_MOVING, _P.STOP, "stale perception", lambda f: f.stale),
    Transition(_MOVING, _P.STOP, "step query not newer than the last one used", lambda f: f.query_reused),
    Transition(_MOVING, _P.STOP, "no ground", lambda f: not f.ground),
    Transition(_MOVING, _P.STOP, "untrustworthy perception", lambda f: not f.trustworthy,
               lambda f: ", ".join(f.untrustworthy_reasons)),
    Transition(frozenset({_P.CROSS_AFFECTED}), _P.STOP, "no frame since the last heel strike",
               lambda f: not f.frame_after_step),
    Transition(frozenset({_P.STOP}), _P.CROSS_ABLED, "recovered while straddling",
               lambda f: f.straddling and f.joint_fault is None and f.imu_fault is None and not f.latched
               and f.perception_ok and f.frame_after_step),
    Transition(frozenset({_P.STOP}), _P.WALK, "recovered", lambda f: not f.straddling and f.stop_cleared),
    Transition(frozenset({_P.CROSS_AFFECTED}), _P.CROSS_ABLED, "affected leg over",
               lambda f: f.landed_beyond and f.perception_ok),
    Transition(frozenset({_P.CROSS_ABLED}), _P.WALK, "crossing complete", lambda f: f.landed_beyond),
    # WALK as a source: a stop that resumes (STOP -> WALK) must not walk on past a vanished obstacle.
    Transition(frozenset({_P.WALK, _P.APPROACH}), _P.STOP, "obstacle lost while approaching",
               lambda f: f.obstacle_lost, latches=True),
    Transition(frozenset({_P.WALK, _P.APPROACH}), _P.STOP, "obstacle not measured",
               lambda f: f.unmeasured_stop),
    Transition(frozenset({_P.WALK, _P.APPROACH}), _P.TURN, "not crossable",
               lambda f: f.obstacle_ahead and not f.crossable, lambda f: f.crossable_reason),
    Transition(frozenset({_P.WALK, _P.APPROACH}), _P.TURN, "not enough free ground beyond the obstacle",
               lambda f: f.obstacle_ahead and not f.landing_free),
    Transition(frozenset({_P.TURN}), _P.WALK, "path clear", lambda f: not f.obstacle_ahead),
    Transition(frozenset({_P.TURN}), _P.APPROACH, "crossable again", lambda f: f.crossable_confirmed),
    Transition(frozenset({_P.WALK}), _P.STOP, "no free ground ahead", lambda f: not f.obstacle_ahead
               and not f.free_ground),
    Transition(frozenset({_P.WALK}), _P.APPROACH, "obstacle ahead", lambda f: f.obstacle_ahead),
    Transition(frozenset({_P.APPROACH}), _P.WALK, "obstacle gone", lambda f: not f.obstacle_ahead),
    # latched: the toe is inside the buffer, perhaps at or past the obstacle, and a later frame (the foot
    # now on the obstacle's near part, its far part looking like an obstacle ahead) must not walk on (a
    # simulated trial did). Outside the buffer a fresh look may plan a step again: a toe measured 0.3 mm
    # inside the perception error's band, and 2.8 mm outside it one frame later, stopped a trial for good.
    Transition(frozenset({_P.APPROACH}), _P.STOP, "toe inside the safety buffer",
               lambda f: _approach("stop")(f) and f.approach.latches, lambda f: f.approach.reason, latches=True),
    Transition(frozenset({_P.APPROACH}), _P.STOP, "no safe approach step", _approach("stop"),
               lambda f: f.approach.reason),
    Transition(frozenset({_P.APPROACH}), _P.TURN, "crossing window unreachable", _approach("turn"),
               lambda f: f.approach.reason),
    Transition(frozenset({_P.APPROACH}), _P.STOP, "no frame since the last heel strike",
               lambda f: _approach("cross")(f) and not f.frame_after_step),
    Transition(frozenset({_P.APPROACH}), _P.CROSS_AFFECTED, "in the crossing window",
               lambda f: f.perception_ok and f.frame_after_step and _approach("cross")(f),
               lambda f: f.approach.reason),
)
"""The whole state machine, in priority order (the first row that applies fires)."""


@dataclass
class GaitStateMachine:
    """The current phase and the log of every transition."""

    phase: GaitPhase = GaitPhase.WALK
    """Where the machine is."""
    log: list[TransitionRecord] = field(default_factory=list)
    """Every transition so far, oldest first."""

    def update(self, facts: StepFacts) -> GaitPhase:
        """Fire transitions on ``facts`` until none applies and return the phase. Each phase is entered at
        most once per call. Entering a crossing phase ends the chain (its step has to happen before its
        own rows, about where that step landed, can be judged), and so does entering STOP (leaving it
        takes a new look, and a latched stop must not be left on the facts that caused it)."""
        visited = {self.phase}
        while self.phase not in _ENDS_CHAIN or len(visited) == 1:
            row = next((r for r in TRANSITIONS if self.phase in r.sources and r.guard(facts)), None)
            # Back to a phase of this chain means the facts conflict; only a stop may still be taken.
            if row is None or (row.target in visited and row.target != GaitPhase.STOP):
                return self.phase
            detail = row.detail(facts)
            reason = f"{row.reason}: {detail}" if detail else row.reason
            self.log.append(TransitionRecord(facts.t, self.phase, row.target, reason, row.latches))
            _log.info("t=%.3f %s -> %s (%s)", facts.t, self.phase.name, row.target.name, reason)
            self.phase = row.target
            visited.add(row.target)
        return self.phase

    def latch(self, t: float, reason: str) -> None:
        """Log a latch that arises while already stopped (a joint fault in STOP) as a STOP -> STOP record:
        no row may have STOP as source and target, since the chain would loop on it."""
        self.log.append(TransitionRecord(t, self.phase, self.phase, reason, latches=True))
        _log.warning("t=%.3f %s latched (%s)", t, self.phase.name, reason)
