"""Every row of the state machine's table, the refusals, and the rule that no crossing state is ever
entered on missing, stale or untrustworthy perception."""

import numpy as np
import pytest

from exocross.control import TRANSITIONS, ApproachStep, GaitPhase, GaitStateMachine, StepFacts

P = GaitPhase
_STEP = ApproachStep(action="step", reason="step", step_length_m=0.4, mu=1.0, predicted_gap_m=1.0)

# Facts that fire each row (by its reason), on top of healthy defaults.
_FIRING = {
    "joint fault": dict(joint_fault="encoder lost"),
    "IMU fault": dict(imu_fault="no data"),
    "no step query": dict(query_missing=True),
    "stale perception": dict(stale=True),
    "step query not newer than the last one used": dict(query_reused=True),
    "no ground": dict(ground=False),
    "untrustworthy perception": dict(trustworthy=False, untrustworthy_reasons=("pose lost",)),
    "no frame since the last heel strike": dict(frame_after_step=False, obstacle_ahead=True,
                                                approach=ApproachStep(action="cross", reason="toe 0.1 m")),
    "recovered while straddling": dict(straddling=True),
    "recovered": dict(),
    "affected leg did not land beyond the obstacle": dict(landed_beyond=False),
    "affected leg over": dict(landed_beyond=True),
    "abled leg did not land beyond the obstacle": dict(landed_beyond=False),
    "crossing complete": dict(landed_beyond=True),
    "obstacle not measured": dict(obstacle_ahead=True, obstacle_measured=False),
    "not crossable": dict(obstacle_ahead=True, crossable=False, crossable_reason="too high"),
    "not enough free ground beyond the obstacle": dict(obstacle_ahead=True, landing_free=False),
    "obstacle lost while approaching": dict(obstacle_lost=True),
    "path clear": dict(obstacle_ahead=False),
    "crossable again": dict(obstacle_ahead=True, crossable_confirmed=True),
    "no free ground ahead": dict(free_ground=False),
    "obstacle ahead": dict(obstacle_ahead=True, approach=_STEP),
    "obstacle gone": dict(obstacle_ahead=False),
    "toe inside the safety buffer": dict(obstacle_ahead=True,
                                         approach=ApproachStep(action="stop", reason="toe inside", latches=True)),
    "no safe approach step": dict(obstacle_ahead=True, approach=ApproachStep(action="stop", reason="toe inside")),
    "crossing window unreachable": dict(obstacle_ahead=True, approach=ApproachStep(action="turn", reason="no window")),
    "in the crossing window": dict(obstacle_ahead=True, approach=ApproachStep(action="cross", reason="toe 0.1 m")),
}

_CASES = [(row, source) for row in TRANSITIONS for source in sorted(row.sources)]


def test_every_row_has_firing_facts():
    """Cover every row of the table with facts that fire it (a new row needs a case here)."""
    assert {row.reason for row in TRANSITIONS} == set(_FIRING)


@pytest.mark.parametrize("row, source", _CASES, ids=[f"{s.name}-{r.reason}" for r, s in _CASES])
def test_transition(row, source):
    """Fire the row from each of its sources and log it with its reason (a crossing step that landed
    beyond, where the source is a crossing phase: a step that fell short is judged first)."""
    machine = GaitStateMachine(phase=source)
    landed = dict(landed_beyond=True) if source in (P.CROSS_AFFECTED, P.CROSS_ABLED) else {}
    machine.update(StepFacts(t=1.5, **{**landed, **_FIRING[row.reason]}))
    first = machine.log[0]
    assert (first.source, first.target) == (source, row.target)
    assert first.reason.startswith(row.reason) and first.t == 1.5 and first.latches == row.latches


@pytest.mark.parametrize("source", [P.WALK, P.APPROACH, P.TURN])
def test_edge_healthy_facts_keep_the_phase(source):
    """Stay in WALK, APPROACH (planned step) or TURN when nothing changes, and log nothing."""
    facts = {P.WALK: dict(), P.APPROACH: dict(obstacle_ahead=True, approach=_STEP),
             P.TURN: dict(obstacle_ahead=True, crossable=False)}[source]
    machine = GaitStateMachine(phase=source)
    assert machine.update(StepFacts(t=0.0, **facts)) == source and machine.log == []


def test_chain_walk_to_cross_in_one_update():
    """Go WALK -> APPROACH -> CROSS_AFFECTED in one update when the toe is already in the window, and stop there."""
    machine = GaitStateMachine(phase=P.WALK)
    assert machine.update(StepFacts(t=0.0, **_FIRING["in the crossing window"])) == P.CROSS_AFFECTED
    assert [(r.source, r.target) for r in machine.log] == [(P.WALK, P.APPROACH), (P.APPROACH, P.CROSS_AFFECTED)]


def test_crossing_phase_takes_its_step():
    """Enter CROSS_ABLED without judging its own landing in the same update."""
    machine = GaitStateMachine(phase=P.CROSS_AFFECTED)
    assert machine.update(StepFacts(t=0.0, landed_beyond=True)) == P.CROSS_ABLED
    assert len(machine.log) == 1


@pytest.mark.parametrize("refusal", ["no step query", "stale perception", "no ground", "untrustworthy perception",
                                     "joint fault", "IMU fault"])
@pytest.mark.parametrize("source", [P.WALK, P.APPROACH, P.CROSS_AFFECTED, P.CROSS_ABLED, P.TURN])
def test_refusals_win_over_crossing(refusal, source):
    """Stop, with the refusal's reason, even where the planner or the landing would otherwise cross on."""
    facts = StepFacts(t=0.0, **{**_FIRING["in the crossing window"], "landed_beyond": True, **_FIRING[refusal]})
    machine = GaitStateMachine(phase=source)
    assert machine.update(facts) == P.STOP
    assert machine.log[0].reason.startswith(refusal)


@pytest.mark.parametrize("refusal", ["no step query", "stale perception", "no ground", "untrustworthy perception",
                                     "joint fault", "IMU fault"])
def test_straddling_stop_waits(refusal):
    """Stay stopped while straddling until the refusal is gone, then resume with the abled leg."""
    machine = GaitStateMachine(phase=P.STOP)
    assert machine.update(StepFacts(t=0.0, straddling=True, **_FIRING[refusal])) == P.STOP and not machine.log
    assert machine.update(StepFacts(t=1.0, straddling=True)) == P.CROSS_ABLED


def test_stop_ends_the_chain():
    """Enter STOP and stay there within one update, though the facts would otherwise let it resume."""
    machine = GaitStateMachine(phase=P.CROSS_AFFECTED)
    assert machine.update(StepFacts(t=0.0, landed_beyond=False)) == P.STOP
    assert [(r.source, r.target, r.latches) for r in machine.log] == [(P.CROSS_AFFECTED, P.STOP, True)]


def test_latched_stop_needs_a_person():
    """Stay stopped on a latched stop although every fact is healthy."""
    machine = GaitStateMachine(phase=P.STOP)
    assert machine.update(StepFacts(t=0.0, latched=True)) == P.STOP
    assert machine.update(StepFacts(t=0.0, latched=True, straddling=True)) == P.STOP
    assert machine.log == []


def test_stop_stays_while_the_toe_is_inside_the_buffer():
    """Not resume walking while the planner would stop the next step again."""
    machine = GaitStateMachine(phase=P.STOP)
    assert machine.update(StepFacts(t=0.0, **_FIRING["no safe approach step"])) == P.STOP and not machine.log


def test_a_stop_in_the_error_band_resumes_into_the_crossing():
    """A toe measured inside the perception error beyond the buffer stops, unlatched; the next fresh query
    that measures it in the window resumes and starts the crossing in the same update. A toe inside the
    buffer itself latches, and the same good query leaves it stopped."""
    machine = GaitStateMachine(phase=P.APPROACH)
    assert machine.update(StepFacts(t=0.0, **_FIRING["no safe approach step"])) == P.STOP
    assert machine.update(StepFacts(t=1.0, **_FIRING["in the crossing window"])) == P.CROSS_AFFECTED
    assert [r.reason.split(":")[0] for r in machine.log] == ["no safe approach step", "recovered", "obstacle ahead",
                                                             "in the crossing window"]
    latched = GaitStateMachine(phase=P.APPROACH)
    assert latched.update(StepFacts(t=0.0, **_FIRING["toe inside the safety buffer"])) == P.STOP
    assert latched.log[-1].latches
    assert latched.update(StepFacts(t=1.0, latched=True, **_FIRING["in the crossing window"])) == P.STOP


def test_never_cross_on_bad_perception():
    """Enter no crossing phase from any phase under any mix of facts while perception is not usable."""
    rng = np.random.default_rng(2345)
    approaches = [None, _STEP, *(ApproachStep(action=a, reason=a) for a in ("cross", "stop", "turn"))]
    flags = ("query_missing", "stale", "ground", "trustworthy", "obstacle_ahead", "obstacle_measured", "crossable",
             "landing_free", "straddling", "landed_beyond", "latched")
    entered = 0
    for _ in range(6000):
        facts = StepFacts(t=0.0, approach=approaches[rng.integers(len(approaches))],
                          **{name: bool(rng.integers(2)) for name in flags})
        machine = GaitStateMachine(phase=P(int(rng.integers(1, 7))))
        machine.update(facts)
        crossing_entries = [r for r in machine.log if r.target in (P.CROSS_AFFECTED, P.CROSS_ABLED)]
        entered += len(crossing_entries)
        if not facts.perception_ok:
            assert not crossing_entries, (facts, machine.log)
    assert entered > 30  # the mix does reach the crossing phases when perception is good
