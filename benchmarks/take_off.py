"""Our runs beside the authors' released code, seed by seed: when does each seed's training accuracy take off?

    # the authors' run folder (its tensorboard files) -> one small CSV of env step and train final accuracy
    python benchmarks/take_off.py extract ~/runs/jax_sac/seed_2 \\
        --out benchmarks/results/<folder>/<env>/theirs/<method>/seed_2.csv
    # the table, the take-off steps and the plot of a results folder
    python benchmarks/take_off.py report benchmarks/results/<folder>

The folder's layout and how each side's windows are read: ``sb3_apple/experiments/take_off.py``.
"""

from __future__ import annotations

import argparse
import csv
import os
from pathlib import Path

import numpy as np

from sb3_apple.cli.common import HelpFormatter
from sb3_apple.experiments.paper import PaperCurves, default_paper_curves
from sb3_apple.experiments.take_off import THRESHOLD, WINDOW, report

# The tags of the authors' logger: env steps per logger step, and the accuracy at the episodes' last step
THEIR_STEPS, THEIR_ACCURACY = "axes/train_env_steps", "train_env/final_accuracy"


def extract_theirs(run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """(env steps, train final accuracy) of every value the authors' logger wrote in ``run_dir``.

    A resumed run writes one tensorboard file per start, and a start that was killed after its last checkpoint logged
    steps that the next start repeats; the later file's value of a logger step wins.
    """
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = sorted(run_dir.glob("events.out.tfevents.*"), key=lambda path: path.stat().st_mtime)
    if not files:
        raise FileNotFoundError(f"{run_dir} holds no tensorboard files (events.out.tfevents.*): is it the run's folder "
                                "(its hydra.run.dir)?")
    env_steps: dict[int, float] = {}
    accuracy: dict[int, float] = {}
    for path in files:
        events = EventAccumulator(str(path), size_guidance={"scalars": 0})
        events.Reload()
        tags = events.Tags()["scalars"]
        for tag, into in ((THEIR_STEPS, env_steps), (THEIR_ACCURACY, accuracy)):
            if tag in tags:
                into.update({event.step: event.value for event in events.Scalars(tag)})
    if not accuracy:
        raise ValueError(f"{run_dir}: no {THEIR_ACCURACY!r} was logged; did the run reach its first training episodes?")
    logger_steps = np.array(sorted(env_steps))
    known = np.array([env_steps[step] for step in logger_steps])
    steps = np.array(sorted(accuracy))
    # Their logger writes the env-step axis at every logger step; interpolate for a value logged between two.
    return np.interp(steps, logger_steps, known), np.array([accuracy[step] for step in steps])


def write_theirs(run_dir: Path, out: Path) -> None:
    steps, values = extract_theirs(run_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    temporary = out.with_name(out.name + ".tmp")
    with temporary.open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(["step", "train_accuracy_final"])
        writer.writerows([int(step), f"{value:.6g}"] for step, value in zip(steps, values, strict=True))
    os.replace(temporary, out)
    print(f"wrote {out}: {len(steps)} values to env step {int(steps[-1]):,}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    extract = commands.add_parser("extract", help="the authors' tensorboard files -> a CSV of train final accuracy",
                                  formatter_class=HelpFormatter)
    extract.add_argument("run_dir", type=Path, help="the authors' run folder (its hydra.run.dir)")
    extract.add_argument("--out", type=Path, required=True, help="the CSV to write (step, train_accuracy_final)")
    show = commands.add_parser("report", help="print a results folder's comparison and draw take_off.png",
                               formatter_class=HelpFormatter)
    show.add_argument("folder", type=Path, help="a benchmarks/results/ folder whose results.json names 'theirs'")
    show.add_argument("--paper-curves", type=Path, default=default_paper_curves(),
                      help="the paper's apple_paper_curves folder")
    show.add_argument("--window", type=int, default=WINDOW, help="env steps per window")
    show.add_argument("--threshold", type=float, default=THRESHOLD, help="the accuracy that counts as take-off")
    args = parser.parse_args()
    if args.command == "extract":
        write_theirs(args.run_dir, args.out)
    else:
        print("\n".join(report(args.folder, PaperCurves(args.paper_curves), args.window, args.threshold)))


if __name__ == "__main__":
    main()
