"""A minimal exoskeleton behind exocross's control interface, run in shadow mode on the demo walk.

``LoggingExo`` implements ``exocross.control.ExoInterface`` for an exoskeleton that stands still: it
reads constant joint angles (mid-gait, the abled leg ahead) and logs every joint command instead of
driving motors. Every camera frame goes through perception and the tracker; the controller is then
asked with the tracker's step query, as it would be before a step, and its command is tracked by the
joint controller until the next frame. This is the bench test to run before a real exoskeleton
moves: the decisions and the torques it would get, with the actuators off. On hardware the step
loop calls ``execute_step`` once per step instead (``sim/loop.py``'s ``run_trial`` shows it).

``--withhold`` drops frames before perception (a stalled camera, a busy computer): the step query
then ages, and the controller stops once it is older than ``planner.max_perception_age_s``.

    .venv/bin/python docs/examples/exo_minimal.py --scene one-box --frames 6 --withhold 1 2 3 4 5
"""

import argparse
import itertools
import sys
from dataclasses import dataclass, field, replace

import numpy as np
import warp as wp

from exocross.control import ExoConfig, GaitController, GaitPhase, ImuReading, JointReading, StepEvent, reading_fault
from exocross.control.controller import StepCommand
from exocross.control.joint_pid import leg_slice
from exocross.control.kinematics import ankle_ahead_of_hip
from exocross.control.trajectory import step_end_pose
from exocross.pipeline import DemoSceneConfig, FrameSourceDemo, Perception, PerceptionConfig, open_source
from exocross.pipeline.cli import TRACKING_MODES, make_tracker
from exocross.pipeline.device import start_warp
from exocross.pipeline.settings import read_settings

PERCEPTION_LATENCY_S = 0.03
"""The step query is asked this long after its frame was taken (perception's time on a CPU, roughly):
a query is never as fresh as its frame."""


class LoggingExo:
    """``ExoInterface`` of an exoskeleton that does not move: constant joint angles, commands logged.

    Args:
        angles_rad: The joint angles it reports [rad], shape (4,) in ``JOINT_NAMES`` order.
    """

    def __init__(self, angles_rad: np.ndarray):
        self.angles_rad = np.array(angles_rad, dtype=float)
        self.t = 0.0
        """The exoskeleton's clock [s]; here the same clock as the camera's, set by the loop."""
        self.torques_sent: list[np.ndarray] = []
        self.targets_sent: list[tuple[np.ndarray, np.ndarray]] = []

    def read_joints(self) -> JointReading:
        return JointReading(t=self.t, angles_rad=self.angles_rad.copy(), rates_rad_s=np.zeros(4))

    def read_imu(self) -> ImuReading:
        return ImuReading(t=self.t, yaw_rad=0.0, pitch_rad=0.0, roll_rad=0.0)

    def send_torques(self, torques_nm: np.ndarray) -> None:
        self.torques_sent.append(np.array(torques_nm, dtype=float))

    def send_joint_targets(self, angles_rad: np.ndarray, rates_rad_s: np.ndarray) -> None:
        self.targets_sent.append((np.array(angles_rad, dtype=float), np.array(rates_rad_s, dtype=float)))

    def poll_step_events(self) -> tuple[StepEvent, ...]:
        return ()  # a leg that never moves never strikes the floor


@dataclass(frozen=True)
class FrameDecision:
    """What happened at one camera frame."""

    index: int
    """The frame's index in the demo walk."""
    perceived: bool
    """False: the frame was withheld from perception."""
    perception_decision: str | None
    """The frame's own ``path.decision`` (walk / cross / turn / stop), None when withheld."""
    query_age_s: float
    """``StepQuery.newest_observation_age_s``: how old the newest perceived frame was [s]."""
    query_reasons: tuple[str, ...]
    """``StepQuery.reasons``: why the tracker calls its answer untrustworthy (empty: trustworthy)."""
    phase: GaitPhase
    """The controller's phase after this decision."""
    transitions: tuple[str, ...]
    """The state machine's transitions in this decision, ``SOURCE -> TARGET (reason)``; often none."""
    reason: str
    """The controller's reason: its newest transition's, or the planner's for a step within a phase."""
    side: str | None
    """The leg that would step, None while holding (TURN, STOP)."""
    step_length_m: float | None
    """The planned step's length [m], None while holding."""
    latched: str | None
    """Why the controller is in a stop that only ``GaitController.reset`` (a person's check) ends."""


@dataclass
class ShadowRun:
    """A shadow run's record: one ``FrameDecision`` per frame, and the exoskeleton with its command log."""

    exo: LoggingExo
    controller: GaitController
    decisions: list[FrameDecision] = field(default_factory=list)


def trailing_heel_m(angles_rad: np.ndarray, exo: ExoConfig) -> float:
    """The trailing heel along gait x from the joint angles [m]: obstacles behind it are crossed."""
    leg = exo.leg
    ahead = min(float(ankle_ahead_of_hip(*angles_rad[leg_slice(side)], leg)) for side in ("left", "right"))
    return ahead - leg.ankle_to_heel_m - exo.planner.camera_ahead_of_hip_m


def track_command(exo: LoggingExo, controller: GaitController, command: StepCommand, started_s: float,
                  until_s: float) -> None:
    """Run the joint loop on ``command`` (begun at ``started_s``) until ``until_s`` on the exo's clock,
    checking every reading first as ``execute_step`` does."""
    pid = controller.pid
    period = pid.config.control_period_s
    while exo.t + period <= until_s:
        reading = exo.read_joints()
        fault = reading_fault(reading, pid.limits)
        if fault is not None:  # gravity compensation and damping only; the next decision latches the fault
            exo.send_torques(pid.safe_torques(reading.angles_rad, reading.rates_rad_s))
            return
        q_ref, qd_ref = command.reference(exo.t - started_s)
        exo.send_torques(pid.torques(q_ref, qd_ref, reading.angles_rad, reading.rates_rad_s,
                                     feedback_scale=command.feedback_scale))
        exo.t += period
    exo.t = until_s


def demo_source(scene: str):
    """The demo walk: "walk" is ``exocross run demo`` (two boxes 31 cm apart, judged as one: too long to
    cross); "one-box" the same walk with its first box alone (10 cm high, 20 cm deep: crossable)."""
    if scene == "walk":
        return open_source("demo", device="cpu")
    return FrameSourceDemo(DemoSceneConfig.walk(boxes=DemoSceneConfig().boxes[:1]), device="cpu")


def run_shadow(frames: int, withhold: set[int] = frozenset(), *, scene: str = "walk", tracking: str = "positional",
               latency_s: float = PERCEPTION_LATENCY_S, config_path: str | None = None) -> ShadowRun:
    """Perception, tracker and controller on the first ``frames`` frames of the demo ``scene``
    (``demo_source``), the frames in ``withhold`` kept from perception, each step query asked
    ``latency_s`` after its frame."""
    settings = read_settings(config_path) if config_path else None
    perception_config = settings.perception if settings else PerceptionConfig()
    exo_config = settings.exo if settings and settings.exo else ExoConfig()
    # perception's own crossable verdict must use the exoskeleton's limits, as the simulator arranges
    perception_config = replace(perception_config, path=replace(
        perception_config.path, foot_length_m=exo_config.leg.foot_length_m,
        max_step_length_m=exo_config.gait.max_step_length_m, max_clearance_m=exo_config.crossing.max_clearance_m,
        margin_m=exo_config.crossing.clearance_margin_m))

    wp.config.log_level = wp.LOG_WARNING  # Warp's banner and module loads would go to stdout, as in the CLI
    start_warp()  # quietly: no CUDA driver warning on a CPU-only machine
    perception = Perception(perception_config, device="cpu")
    tracker = make_tracker(tracking, perception_config)
    controller = GaitController(exo_config)
    # mid-gait with the abled leg ahead: the affected leg is behind, so its turn (a crossing's) is next
    exo = LoggingExo(step_end_pose(np.zeros(4), exo_config.crossing.abled_side, 1.0, exo_config.gait))
    run = ShadowRun(exo=exo, controller=controller)
    command, command_started = None, 0.0
    with demo_source(scene) as source:
        for frame in itertools.islice(source, frames):
            now = frame.t + latency_s
            if command is not None:
                track_command(exo, controller, command, command_started, now)
            exo.t = now
            perceived = frame.index not in withhold
            decision = None
            if perceived:
                result = tracker.update(perception.process(frame), frame)
                decision = result.to_json()["path"]["decision"]
            events = exo.poll_step_events()
            for event in events:  # leg odometry, for the tracker modes that use it
                tracker.add_step(event)
            joints = exo.read_joints()
            query = tracker.query(now, trailing_foot_m=trailing_heel_m(joints.angles_rad, exo_config))
            logged = len(controller.machine.log)
            command = controller.before_step(query, joints, exo.read_imu(), events)
            command_started = now
            transitions = tuple(f"{r.source.name} -> {r.target.name} ({r.reason})"
                                for r in controller.machine.log[logged:])
            run.decisions.append(FrameDecision(
                index=frame.index, perceived=perceived, perception_decision=decision,
                query_age_s=query.newest_observation_age_s, query_reasons=query.reasons, phase=command.phase,
                transitions=transitions, reason=command.reason, side=command.side, step_length_m=command.step_length_m,
                latched=controller.state.latched))
    return run


def describe(decision: FrameDecision) -> str:
    """One line per frame: what perception said, how fresh the query was, what the controller does."""
    seen = f"perception {decision.perception_decision:<5}" if decision.perceived else "withheld        "
    trust = ", ".join(decision.query_reasons) or "trustworthy"
    step = (f"step {decision.side} {decision.step_length_m:.3f} m" if decision.side is not None
            else "hold")
    why = "; ".join(decision.transitions) or decision.reason or "no transition"
    if not decision.transitions and decision.latched:
        why = f"latched: {decision.latched}"
    return (f"frame {decision.index:3d}: {seen} | query age {decision.query_age_s:.3f} s, {trust:<11} | "
            f"{decision.phase.name:<14} {step:<19} | {why}")


def build_parser() -> argparse.ArgumentParser:
    """The example's command line (tests/test_docs.py parses the tutorial's uses of it)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10, help="demo frames to run (default: 10)")
    parser.add_argument("--scene", choices=("walk", "one-box"), default="walk",
                        help="walk: the demo of exocross run demo; one-box: its first box alone (default: walk)")
    parser.add_argument("--withhold", type=int, nargs="*", default=[], metavar="INDEX",
                        help="frame indices kept from perception")
    parser.add_argument("--latency", type=float, default=PERCEPTION_LATENCY_S, metavar="SECONDS",
                        help=f"time from a frame to its step query (default: {PERCEPTION_LATENCY_S})")
    parser.add_argument("--tracking", choices=sorted(TRACKING_MODES), default="positional",
                        help="as exocross run --tracking (default: positional, on the demo's poses)")
    parser.add_argument("--config", help="TOML settings file (exocross config --print-defaults), [exo] included")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    run = run_shadow(args.frames, set(args.withhold), scene=args.scene, tracking=args.tracking,
                     latency_s=args.latency, config_path=args.config)
    for decision in run.decisions:
        print(describe(decision))
    torques = run.exo.torques_sent
    if torques:
        print(f"{len(torques)} torque commands sent; the last [N·m]: {np.round(torques[-1], 2).tolist()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
