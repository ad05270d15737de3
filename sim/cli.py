"""``exocross simulate``: randomised closed-loop trials, in parallel processes, with a report."""

import argparse
import json
import multiprocessing
import signal
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

from exocross.control import ExoConfig
from exocross.pipeline.device import start_warp
from exocross.pipeline.perception import PerceptionConfig

from .camera import SimCameraConfig
from .courses import SCENARIOS, CourseConfig, random_trial
from .errors import SimConfigError
from .loop import TrialConfig, run_trial
from .metrics import format_table, summarize, trial_record
from .report import save_failure, write_report


def simulator_defaults() -> tuple[PerceptionConfig, ExoConfig]:
    """The perception and exoskeleton settings of the simulator where a settings file says nothing: the
    defaults with the self zone widened to 0.40 m (the simulated legs reach further into the image than
    the default's 0.20 m assumes), the accelerometer low-passed over 0.3 s (the guided pelvis jolts at
    every heel strike) and 2 cm of perception error allowed for by the planner."""
    perception = PerceptionConfig()
    perception = replace(perception, ground=replace(perception.ground, self_zone_m=0.40, gravity_time_constant_s=0.3))
    exo = ExoConfig()
    # at 212x120 the far edge at the crossing decision is up to 3.7 cm short (median 6 mm, measured by
    # the trials' crossing_errors_m), so the planner allows 2 cm where the default 1 cm suits 424x240+
    return perception, replace(exo, planner=replace(exo.planner, perception_error_m=0.02))


def base_trial_config(device: str, camera: str, rate_hz: float, perception: PerceptionConfig | None,
                      exo: ExoConfig | None = None) -> TrialConfig:
    """The settings every trial starts from.

    Args:
        device: Warp device of rendering and perception.
        camera: "WIDTHxHEIGHT" of the simulated depth camera; its focal length keeps a D435's field of
            view (213 px at 424 px wide).
        rate_hz: Camera frames per second.
        perception: Perception settings; None: ``simulator_defaults``'.
        exo: The simulated exoskeleton's settings; None: ``simulator_defaults``'.
    """
    try:
        width, height = (int(v) for v in camera.lower().split("x"))
    except ValueError:
        raise SimConfigError(f"--camera: expected WIDTHxHEIGHT such as 424x240, got {camera!r}") from None
    focal = 213.0 * width / 424.0
    default_perception, default_exo = simulator_defaults()
    perception = default_perception if perception is None else perception
    exo = default_exo if exo is None else exo
    return TrialConfig(camera=SimCameraConfig(width=width, height=height, fx=focal, fy=focal), camera_rate_hz=rate_hz,
                       exo=exo, perception=perception, device=device, max_steps=40, max_holds=6)


def course_config(scenarios: str | None) -> CourseConfig:
    """The courses of ``--scenarios`` ("cross,shadowed": those, equally often); None: the default mix."""
    if scenarios is None:
        return CourseConfig()
    names = [name.strip() for name in scenarios.split(",") if name.strip()]
    unknown = sorted(set(names) - set(SCENARIOS))
    if unknown or not names:
        raise SimConfigError(f"--scenarios: expected names among {', '.join(SCENARIOS)}, got {scenarios!r}")
    return CourseConfig(scenario_weights=tuple(float(name in names) for name in SCENARIOS))


def _quiet_worker() -> None:
    import warp as wp

    # Ctrl-C is the parent's to handle: it lets the running trials finish and reports them
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    wp.config.log_level = wp.LOG_WARNING  # as the CLI's own process: no banner or module loads
    start_warp()  # nor the CUDA driver probe's warning, once per worker
    try:
        import torch
    except ImportError:
        return
    # one intra-op thread per worker: the workers already fill the cores, and torch's CPU FFT with a
    # thread per core in every worker made frames 2x slower
    torch.set_num_threads(1)


def _run_one(index: int, seed: int, base: TrialConfig, courses: CourseConfig, failures: str | None):
    """One trial in a worker: the record, its foot paths and frame times; a failure saved if asked."""
    trial = random_trial(index, seed, base, courses)
    config = replace(trial.config, keep_frames=failures is not None)
    result = run_trial(trial.course, config, seed=trial.seed)
    record = trial_record(trial, result)
    if failures is not None and not result.success and result.kept_frames:
        record["saved_to"] = str(save_failure(Path(failures), trial, result, record))
    return record, result.foot_paths_m, list(result.frame_times_ms)


def simulate(args: argparse.Namespace, perception: PerceptionConfig | None = None, exo: ExoConfig | None = None) -> int:
    """Run ``args.trials`` trials and report; exit code 0 when they ran (whatever their outcome), 130 when
    Ctrl-C cut the run short (the trials finished by then are reported, ``interrupted`` in the summary)."""
    if args.trials < 1 or args.workers < 1 or args.first_trial < 0:
        raise SimConfigError(f"expected --trials and --workers >= 1 and --first-trial >= 0, got {args.trials}, "
                             f"{args.workers} and {args.first_trial}")
    indices = range(args.first_trial, args.first_trial + args.trials)
    base = base_trial_config(args.device, args.camera, args.rate, perception, exo)
    courses = course_config(getattr(args, "scenarios", None))
    records, foot_paths, frame_times = [], {}, []
    started = time.perf_counter()
    # Each record is on disk as soon as its trial ends (completion order), so a run cut short keeps
    # what it ran; the report at the end rewrites the file sorted by trial index.
    partial = None
    if args.report is not None:
        Path(args.report).mkdir(parents=True, exist_ok=True)
        partial = (Path(args.report) / "trials.jsonl").open("w", encoding="utf-8")

    def collect(outcome):
        record, path, times = outcome
        records.append(record)
        if partial is not None:
            partial.write(json.dumps(record) + "\n")
            partial.flush()
        foot_paths[record["index"]] = path
        frame_times.extend(times)
        if not args.quiet:
            status = "ok" if record["success"] else f"FAILED ({record['end_reason'][:70]})"
            print(f"[{len(records)}/{args.trials}] trial {record['index']} {record['scenario']}: {status}",
                  file=sys.stderr, flush=True)

    failures = None if args.save_failures is None else str(args.save_failures)
    interrupted = False
    try:
        if args.workers == 1:
            for index in indices:
                collect(_run_one(index, args.seed, base, courses, failures))
        else:
            # spawn: each worker starts its own Warp and MuJoCo rather than inheriting a forked runtime
            context = multiprocessing.get_context("spawn")
            pool = ProcessPoolExecutor(max_workers=args.workers, mp_context=context, initializer=_quiet_worker)
            futures = [pool.submit(_run_one, index, args.seed, base, courses, failures)
                       for index in indices]
            try:
                for future in futures:
                    collect(future.result())
            except KeyboardInterrupt:
                # the trials not started are dropped; the ones running finish and are reported too
                print("exocross: interrupted: finishing the trials already running", file=sys.stderr)
                pool.shutdown(wait=True, cancel_futures=True)
                for future in futures[len(records):]:
                    if future.done() and not future.cancelled() and future.exception() is None:
                        collect(future.result())
                raise
            finally:
                pool.shutdown(wait=True, cancel_futures=True)
    except KeyboardInterrupt:
        # a long run cut short still reports the trials it finished
        interrupted = True
        print(f"exocross: simulate interrupted after {len(records)} of {args.trials} trials; reporting those",
              file=sys.stderr)
    finally:
        if partial is not None:
            partial.close()
    if not records:
        return 130
    records.sort(key=lambda r: r["index"])
    summary = summarize(records, frame_times)
    summary.update(seed=args.seed, first_trial=args.first_trial, camera=args.camera, camera_rate_hz=args.rate,
                   device=args.device, workers=args.workers, wall_s=time.perf_counter() - started)
    if interrupted:
        summary.update(interrupted=True, trials_requested=args.trials)
    print(format_table(summary))
    if args.report is not None:
        written = write_report(Path(args.report), summary, records, foot_paths, frame_times)
        print(f"report: {', '.join(str(p) for p in written)}", file=sys.stderr)
    return 130 if interrupted else 0
