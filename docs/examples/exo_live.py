"""A gait controller's side of the live runtime: subscribe to perception's results, ask the tracker at step time.

``FrameRuntime`` reads the source on its own thread and runs perception and the tracker on the newest frame;
the frames that came while it was busy are dropped and counted. ``StepQueries`` is what a controller
subscribes: it keeps the newest result and answers ``query()`` with the tracker's step query for *now*,
taking the runtime's processing lock so that the tracker is never read half way through a frame. Here the
"controller" only asks once per result and prints what it would be told; on an exoskeleton its own step
loop (``execute_step``, another thread) asks before each step.

    .venv/bin/python docs/examples/exo_live.py fixtures/demo_160x120

A recorded source plays at the rate of its time stamps (as ``exocross run --realtime``); ``realsense`` is the
live camera.
"""

import argparse
import sys
import threading

import warp as wp

from exocross.pipeline import FrameRuntime, LiveResult, Perception, PerceptionConfig, open_source
from exocross.pipeline.cli import make_tracker
from exocross.pipeline.device import start_warp


class StepQueries:
    """The controller's subscription: the newest result, and the tracker's step query on demand.

    Args:
        runtime: The runtime whose results this subscribes to.
        tracker: The tracker its step runs (the one ``query`` asks).
    """

    def __init__(self, runtime: FrameRuntime, tracker):
        self.runtime = runtime
        self.tracker = tracker
        self.latest: LiveResult | None = None
        self._lock = threading.Lock()
        runtime.subscribe(self.on_result)

    def on_result(self, live: LiveResult) -> None:
        """Called on the processing thread with every result: keep it and return at once."""
        with self._lock:
            self.latest = live

    def query(self, trailing_foot_m: float | None = None):
        """The step query for now, on the source's clock (the newest frame's time plus the time since it
        arrived, so its age counts perception's latency), or None before the first result: the controller
        then stops ("no step query")."""
        with self._lock:
            latest = self.latest
        if latest is None:
            return None
        now = latest.frame.t + (self.runtime.clock() - latest.arrived_s)
        with self.runtime.processing_lock:
            return self.tracker.query(now, trailing_foot_m=trailing_foot_m)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", nargs="?", default="fixtures/demo_160x120",
                        help="as exocross run SOURCE (default: the fixture recording)")
    parser.add_argument("--results", type=int, default=0, help="stop after this many results (default: the end)")
    args = parser.parse_args(argv)

    wp.config.log_level = wp.LOG_WARNING  # Warp's banner would go to stdout
    start_warp()
    config = PerceptionConfig()
    perception = Perception(config, device="cpu")
    tracker = make_tracker("positional", config)

    def perceive_and_track(frame):
        return tracker.update(perception.process(frame), frame)

    source = open_source(args.source, device="cpu")
    with source, FrameRuntime(source, perceive_and_track, pace=args.source != "realsense") as runtime:
        controller = StepQueries(runtime, tracker)
        for count, live in enumerate(runtime.results(), start=1):
            query = controller.query()
            reasons = ", ".join(query.reasons) or "trustworthy"
            print(f"frame {live.frame.index:3d} ({live.dropped_frames} dropped before it): "
                  f"{live.result.path['decision']:<5} in {live.result.timing_ms['capture_to_result']:.0f} ms | "
                  f"query age {query.newest_observation_age_s:.3f} s, {reasons}")
            if count == args.results:
                break
    print(f"{runtime.processed_count} processed, {runtime.dropped_count} dropped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
