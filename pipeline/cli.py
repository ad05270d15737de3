"""The ``exocross`` command line (SPEC section 4)."""

import argparse
import contextlib
import os
import sys
import time
from pathlib import Path

import warp as wp

from exocross.kernels import KernelError

from .device import describe_device, resolve_device, start_warp
from .errors import ConfigError, PipelineError

EXIT_BAD_INPUT = 2


def _device(args) -> wp.Device:
    """Start Warp, resolve ``--device`` and, unless ``--quiet``, say on stderr which device runs."""
    start_warp(verbose=args.verbose or args.debug)
    device = resolve_device(args.device)
    if not args.quiet:
        print(f"exocross: {args.command} on {describe_device(device)}", file=sys.stderr)
    return device


def _cmd_run(args) -> int:
    from tqdm import tqdm

    from .overlay import OverlayWriter, draw_overlay, read_layers
    from .perception import Perception, PerceptionConfig
    from .rerun_view import RerunView, read_cloud
    from .results import ResultWriter
    from .runtime import FrameRuntime
    from .sources import open_source

    config = PerceptionConfig.from_file(args.config) if args.config else PerceptionConfig()
    device = _device(args)
    viewing = args.rerun is not None
    # a live camera does not wait for perception: its frames go through the runtime's newest-frame hand-off,
    # and --realtime plays a recorded source that way at the rate of its time stamps
    live_camera = str(args.source) == "realsense"
    live = live_camera or args.realtime
    with wp.ScopedDevice(device):
        perception = Perception(config, device=device)
        source = open_source(args.source, device=device)
        tracker = make_tracker(args.tracking, config)
        out = ResultWriter(args.out if args.out else sys.stdout, timing=not args.no_timing)
        overlay = OverlayWriter(args.overlay) if args.overlay else contextlib.nullcontext()
        viewer = RerunView(args.rerun) if viewing else contextlib.nullcontext()
        drawn = {}   # what the overlay and the viewer read of the frame perception has just processed

        def perceive_and_track(frame):
            seen = perception.process(frame)
            # perception's buffers hold this frame only until the next one: read them before the tracker
            drawn["layers"] = read_layers(perception, seen.to_json()) if args.overlay else None
            drawn["cloud"] = read_cloud(perception) if viewing else None
            return tracker.update(seen, frame)

        runtime = FrameRuntime(source, perceive_and_track, pace=not live_camera) if live else None
        # a progress bar is for a terminal: in a log its carriage-return frames bury the lines that matter
        # the runtime is left before the source: its capture thread stops reading first
        with source, out, overlay, viewer, runtime or contextlib.nullcontext(), \
                tqdm(total=source.frame_count, unit="frame", desc="exocross run",
                     disable=args.quiet or not sys.stderr.isatty(), file=sys.stderr) as progress:
            warned = False

            def emit(frame, result, entry, dropped: int) -> None:
                """Write one processed frame: ``entry`` is the result line (a ``LiveResult`` from the runtime)."""
                nonlocal warned
                out.write(entry)
                if args.overlay:
                    image = draw_overlay(frame, result.to_json(), drawn["layers"], config.similarity.corridor_width_m)
                    overlay.write(image, frame.index, frame.t)
                if viewing:
                    viewer.log(frame, result.to_json(), drawn["cloud"])
                progress.update(1 + dropped)
                if result.tracking["pose_source"] == "lost" and not warned:
                    progress.write(f"exocross: warning: frame {frame.index}: --tracking {args.tracking} has no pose "
                                   f"({result.tracking['pose_problem']}); obstacles are reported untracked until "
                                   "one comes", file=sys.stderr)
                    warned = True

            if live:
                for published in runtime.results():
                    emit(published.frame, published.result, published, published.dropped_frames)
            else:
                for frame in source:
                    result = perceive_and_track(frame)
                    emit(frame, result, result, 0)
    dropped_note = f" ({runtime.dropped_count} dropped while perception was busy)" if live else ""
    if args.out and not args.quiet:
        print(f"exocross: {out.count} frames -> {args.out}{dropped_note}", file=sys.stderr)
    if args.overlay and not args.quiet:
        print(f"exocross: {overlay.count} overlays -> {args.overlay}", file=sys.stderr)
    if viewing and not args.quiet:
        print(f"exocross: {viewer.count} frames -> rerun {args.rerun or '(viewer)'}", file=sys.stderr)
    return 0


TRACKING_MODES = {"visual": "none", "positional": "recorded", "odometry": "odometry"}
"""``--tracking`` choices and the tracker's pose mode behind each."""


def make_tracker(mode: str, config):
    """The tracker of ``exocross run --tracking MODE`` for a ``PerceptionConfig``."""
    from .odometry import FrameOdometry
    from .poses import OdometryPoses, RecordedPoses
    from .tracking import Tracker, ViewGeometry

    pose_mode = TRACKING_MODES[mode]
    pose_source = None
    if pose_mode == "recorded":
        pose_source = RecordedPoses()
    elif pose_mode == "odometry":
        pose_source = OdometryPoses(FrameOdometry(config.odometry))
    view = ViewGeometry(self_zone_m=config.ground.self_zone_m, max_distance_m=config.ground.max_candidate_distance_m,
                        corridor_width_m=config.similarity.corridor_width_m)
    return Tracker(config.tracking, pose_mode=pose_mode, pose_source=pose_source, path=config.path, view=view)


def _cmd_record(args) -> int:
    from .realsense import FrameSourceRealSense
    from .recording import RecordingWriter

    # a recording holds what the camera saw: an unplug ends it (exit 2, the frames before it kept) rather
    # than filling it with the live source's camera_disconnected stand-ins
    source = FrameSourceRealSense(width=args.width, height=args.height, fps=args.fps, reconnect=False)
    deadline = time.monotonic() + args.seconds if args.seconds else None
    with source:
        frames = iter(source)
        first = next(frames)
        with RecordingWriter(args.out_dir, first.intrinsics, first.depth_scale,
                             extra_meta={"sensor": source.device_name, "source": "exocross record"}) as writer:
            writer.write(first)
            try:
                for frame in frames:
                    writer.write(frame)
                    enough = args.frames and writer.frame_count >= args.frames
                    if enough or (deadline and time.monotonic() > deadline):
                        break
            except KeyboardInterrupt:
                pass
    print(f"exocross: {writer.frame_count} frames -> {args.out_dir}", file=sys.stderr)
    return 0


def _cmd_calibrate(args) -> int:
    import json

    from .calibrate import format_report, measure, read_labels, summarize
    from .perception import Perception, PerceptionConfig

    config = PerceptionConfig.from_file(args.config) if args.config else PerceptionConfig()
    device = _device(args)
    with wp.ScopedDevice(device):
        report = summarize(measure(Perception(config, device=device), read_labels(args.labels)))
    print(format_report(report))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    return 0


def _cmd_bench(args) -> int:
    from .bench import RESOLUTIONS, format_bench, run_bench, write_bench
    from .perception import PerceptionConfig

    config = PerceptionConfig.from_file(args.config) if args.config else PerceptionConfig()
    resolutions = RESOLUTIONS if args.resolutions == "all" else []
    for size in [] if resolutions else args.resolutions.split(","):
        width, _, height = size.strip().partition("x")
        if not (width.isdigit() and height.isdigit() and int(width) >= 16 and int(height) >= 16):
            raise ConfigError(f"--resolutions: expected WIDTHxHEIGHT[,...] of at least 16x16 or 'all', got {size!r}")
        resolutions.append((int(width), int(height)))
    device = _device(args)
    with wp.ScopedDevice(device):
        report = run_bench(str(device), frames=args.frames, repeats=args.repeats, config=config,
                           resolutions=tuple(resolutions), frame_stats=args.frame_stats)
    print(format_bench(report))
    if args.json:
        write_bench(report, args.json)
    return 0


def _cmd_simulate(args) -> int:
    from .settings import Settings, read_settings

    try:
        import mujoco  # noqa: F401  (the sim extra)
    except ImportError:
        raise ConfigError("exocross simulate needs the 'sim' extra: pip install 'exocross[sim]'") from None
    # the one import of the simulator outside it (tests/test_packaging.py keeps it so)
    from exocross.sim.cli import simulate, simulator_defaults
    from exocross.sim.errors import SimError

    # a file's settings on top of the simulator's own defaults, not the pipeline's: a file with only
    # [exo.crossing] must not undo the simulator's self zone and accelerometer filter
    perception, exo = simulator_defaults()
    if args.config:
        settings = read_settings(args.config, base=Settings(perception, exo))
        perception, exo = settings.perception, settings.exo
    _device(args)
    try:
        return simulate(args, perception, exo)
    except SimError as exc:
        raise ConfigError(str(exc)) from None


def _cmd_config(args) -> int:
    from .settings import defaults_toml, read_settings

    if args.print_defaults:
        sys.stdout.write(defaults_toml())
        return 0
    settings = read_settings(args.check)
    exo = "; the exoskeleton's too" if settings.exo is not None else ""
    print(f"{args.check}: valid settings{exo}", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``exocross``."""
    parser = argparse.ArgumentParser(prog="exocross", description="Obstacle perception for lower-limb exoskeletons.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")
    sub = parser.add_subparsers(dest="command", required=True)

    # the output options of every command that runs perception
    output = argparse.ArgumentParser(add_help=False)
    loudness = output.add_mutually_exclusive_group()
    loudness.add_argument("-q", "--quiet", action="store_true",
                          help="errors and warnings only: no device line, progress bar or per-trial lines")
    loudness.add_argument("-v", "--verbose", action="store_true",
                          help="also Warp's own start-up report (its banner and CUDA driver probe) on stderr")

    run = sub.add_parser("run", parents=[output],
                         help="run perception on a source and write one JSON line per frame")
    run.add_argument("source", help="recording directory, RealSense .bag, 'realsense' (live) or 'demo'")
    run.add_argument("--out", help="results JSON-lines file (default: standard output)")
    run.add_argument("--overlay", help="draw each frame's perception: a directory of PNGs, or a .mp4 / .avi video")
    run.add_argument("--rerun", nargs="?", const="", metavar="DEST",
                     help="log every frame to a rerun 3-D view (extra viz): alone spawns the viewer; a .rrd path "
                          "saves to that file; rerun+http://HOST:PORT/proxy or HOST:PORT connects to a viewer")
    run.add_argument("--no-timing", action="store_true",
                     help="leave timing_ms out of the results: the same input then gives byte-identical output")
    run.add_argument("--device", default="cpu", help="Warp device: cpu, cuda or cuda:N (default: cpu)")
    run.add_argument("--config", help="TOML (or JSON) settings file (exocross config --print-defaults)")
    run.add_argument("--tracking", choices=sorted(TRACKING_MODES), default="visual",
                     help="visual: obstacles tracked in view; positional: kept out of view with the source's poses; "
                          "odometry: with poses estimated from the frames (default: visual)")
    run.add_argument("--realtime", action="store_true",
                     help="play the source at the rate of its frame time stamps, as a live camera: capture on its "
                          "own thread, perception on the newest frame, dropped_frames in each result ('realsense' "
                          "always runs so)")
    run.set_defaults(handler=_cmd_run)

    calibrate = sub.add_parser("calibrate", parents=[output],
                               help="distance distributions and thresholds from labelled candidates")
    calibrate.add_argument("labels", help="JSON lines of {recording, index, u, v, label: obstacle|artifact}")
    calibrate.add_argument("--config", help="TOML (or JSON) settings file")
    calibrate.add_argument("--device", default="cpu")
    calibrate.add_argument("--json", help="also write the report as JSON")
    calibrate.set_defaults(handler=_cmd_calibrate)

    bench = sub.add_parser("bench", parents=[output],
                           help="per-stage latency on the demo scene against a NumPy/OpenCV baseline timed in the "
                                "same run (baseline_ratio = baseline time / device time)")
    bench.add_argument("--json", help="write the results (SPEC bench format)")
    bench.add_argument("--device", default="cpu",
                       help="Warp device: cpu, cuda or cuda:N (the NumPy baseline runs on the host for every device; "
                            "on CUDA cpu_ratio adds the Warp CPU device)")
    bench.add_argument("--resolutions", default="424x240,640x480",
                       help="comma-separated WIDTHxHEIGHT, or 'all' (424x240, 640x480, 1024x768)")
    bench.add_argument("--frame-stats", action="store_true",
                       help="add per-frame launches, graph replays, host peak RSS and CUDA memory to every row")
    bench.add_argument("--frames", type=int, default=5)
    bench.add_argument("--repeats", type=int, default=4)
    bench.add_argument("--config", help="TOML (or JSON) settings file")
    bench.set_defaults(handler=_cmd_bench)

    simulate = sub.add_parser("simulate", parents=[output],
                              help="closed-loop trials: the simulated exoskeleton walks randomised courses")
    simulate.add_argument("--trials", type=int, default=20, help="randomised trials to run (default: 20)")
    simulate.add_argument("--seed", type=int, default=0, help="seed of the run; trial i is the same for the same seed")
    simulate.add_argument("--first-trial", type=int, default=0,
                          help="index of the first trial, to split a long run over machines or resume one (default: 0)")
    simulate.add_argument("--report", type=Path, help="write summary.json, trials.jsonl and plots into this directory")
    simulate.add_argument("--device", default="cpu", help="Warp device: cpu, cuda or cuda:N (default: cpu)")
    simulate.add_argument("--workers", type=int, default=1, help="trials run in this many processes (default: 1)")
    simulate.add_argument("--save-failures", type=Path,
                          help="write every failed trial as a recording (exocross run replays it) into this directory")
    simulate.add_argument("--camera", default="212x120",
                          help="simulated depth image WIDTHxHEIGHT, a D435's field of view (default: 212x120)")
    simulate.add_argument("--rate", type=float, default=10.0, help="camera frames per second (default: 10)")
    simulate.add_argument("--scenarios", help="comma-separated scenarios to draw from, equally often (cross, pair, "
                          "too_high, too_long, shadowed; default: the first four at 55/15/15/15 %%)")
    simulate.add_argument("--config", help="TOML (or JSON) settings file; its perception settings replace the "
                          "simulator's, its [exo] table the simulated exoskeleton's")
    simulate.set_defaults(handler=_cmd_simulate)

    config = sub.add_parser("config", help="print every setting as TOML, or check a settings file")
    action = config.add_mutually_exclusive_group(required=True)
    action.add_argument("--print-defaults", action="store_true",
                        help="print every setting at its default, with its one-line doc, as TOML")
    action.add_argument("--check", metavar="FILE", help="validate a TOML (or JSON) settings file")
    config.set_defaults(handler=_cmd_config)

    record = sub.add_parser("record", help="save a live RealSense stream as a recording directory")
    record.add_argument("out_dir", type=Path)
    record.add_argument("--frames", type=int, default=0, help="stop after this many frames (default: until Ctrl-C)")
    record.add_argument("--seconds", type=float, default=0.0, help="stop after this long [s]")
    record.add_argument("--width", type=int, default=640)
    record.add_argument("--height", type=int, default=480)
    record.add_argument("--fps", type=int, default=30)
    record.set_defaults(handler=_cmd_record)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``exocross`` console script; returns the exit code."""
    args = build_parser().parse_args(argv)
    # Warp logs its start-up banner and module loads to stdout, where the JSON lines go
    wp.config.log_level = wp.LOG_INFO if args.debug else wp.LOG_WARNING
    try:
        return args.handler(args)
    except (PipelineError, KernelError) as exc:
        if args.debug:
            raise
        print(f"exocross: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("exocross: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader of the results went away (`exocross run demo | head`): stop quietly, as a shell
        # tool does; what is left unflushed goes nowhere instead of raising again at exit
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
