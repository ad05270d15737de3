"""Merge the reports of one long ``exocross simulate`` run split with ``--first-trial`` (over machines,
or resumed after a cut) into the summary of the whole run.

    python bench/sim_merge.py RUN_A RUN_B ... --out DIR

Each RUN is a ``--report`` directory (summary.json and trials.jsonl). The parts must share the seed,
the camera, its rate and the device, and no trial index may appear twice. DIR gets summary.json and
trials.jsonl of all trials (sorted by index) and the table is printed as ``exocross simulate`` prints
it. The parts' plots stay in their own directories. The frame time is the median and 99th percentile
of the trials' median frame times (the parts keep no per-frame times), ``wall_s`` the parts' sum.
"""

import argparse
import json
import sys
from pathlib import Path

from exocross.sim.metrics import format_table, summarize

_SHARED = ("seed", "camera", "camera_rate_hz", "device")


def merge_runs(directories: list[Path]) -> tuple[dict, list[dict]]:
    """The summary of the trials of all ``directories`` and their records, sorted by trial index.

    Raises:
        ValueError: A part without its files, parts of different runs (seed, camera, rate, device), or a
            trial index in two parts.
    """
    summaries, records = [], []
    for directory in directories:
        summary_path, trials_path = Path(directory) / "summary.json", Path(directory) / "trials.jsonl"
        if not summary_path.is_file() or not trials_path.is_file():
            raise ValueError(f"{directory}: expected summary.json and trials.jsonl of an exocross simulate report")
        summaries.append(json.loads(summary_path.read_text(encoding="utf-8")))
        records += [json.loads(line) for line in trials_path.read_text(encoding="utf-8").splitlines() if line]
    for key in _SHARED:
        values = {json.dumps(s.get(key)) for s in summaries}
        if len(values) > 1:
            raise ValueError(f"the parts are not of one run: {key} differs ({', '.join(sorted(values))})")
    indices = [r["index"] for r in records]
    repeated = sorted({i for i in indices if indices.count(i) > 1})
    if repeated:
        raise ValueError(f"trials in more than one part: {repeated[:10]}")
    records.sort(key=lambda r: r["index"])
    summary = summarize(records)
    summary.update({key: summaries[0].get(key) for key in _SHARED})
    summary.update(first_trial=min(indices), parts=[str(d) for d in directories],
                   wall_s=sum(s.get("wall_s", 0.0) for s in summaries),
                   interrupted=any(s.get("interrupted", False) for s in summaries))
    return summary, records


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="--report directories of the parts")
    parser.add_argument("--out", type=Path, required=True,
                        help="directory for the merged summary.json and trials.jsonl")
    args = parser.parse_args(argv)
    try:
        summary, records = merge_runs(args.runs)
    except ValueError as error:
        print(f"sim_merge: {error}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    with (args.out / "trials.jsonl").open("w", encoding="utf-8") as out:
        for record in records:
            out.write(json.dumps(record) + "\n")
    print(format_table(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
