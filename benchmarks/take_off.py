"""Our runs beside the authors' released code, seed by seed: when does each seed's training accuracy take off, and
how do the signals of the two SAC updates (temperature, entropy, critic and prediction losses) compare on the way?

    # the authors' run folder (its tensorboard files) -> one small CSV of env step, train final accuracy and signals
    python benchmarks/take_off.py extract ~/runs/jax_sac/seed_2 \\
        --out benchmarks/results/<folder>/<env>/theirs/<method>/seed_2.csv
    # our run folder (its tb/ files) -> the same signals, beside its curve.csv
    python benchmarks/take_off.py extract ~/runs/<out>/<env>/runs/<method>/seed_0 \\
        --out benchmarks/results/<folder>/<env>/runs/<method>/seed_0/signals.csv
    # the tables, the take-off steps and the plots of a results folder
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
from sb3_apple.experiments.take_off import SIGNALS, THRESHOLD, WINDOW, report

# The authors' logger writes the env steps of each logger step under this tag; ours logs against env steps.
THEIR_STEPS = "axes/train_env_steps"
# Each column's tag in the authors' logger and in ours (None: read from curve.csv instead). Both critic losses are
# the sum over the two critics of the mean squared TD error; both entropies the one-sample -log pi of the
# temperature's loss; both prediction losses the actor step's mean over the valid steps; the Q-value is their first
# critic's mean over the batch, ours both critics' (from 2026-12-21; runs before have no column).
TAGS = {
    "train_accuracy_final": ("train_env/final_accuracy", None),
    "alpha": ("sac/actor/alpha", "train/ent_coef"),
    "entropy": ("sac/actor/entropy", "train/entropy"),
    "critic_loss": ("sac/critic/qf_loss", "train/critic_loss"),
    "prediction_loss": ("sac/actor/prediction_loss", "train/prediction_loss"),
    "q_value": ("sac/critic/qf0_values", "train/q_value"),
}
assert set(TAGS) == {"train_accuracy_final", *SIGNALS}


def read_scalars(files: list[Path], tags: set[str]) -> dict[str, dict[int, float]]:
    """``{tag: {logger step: value}}`` over ``files`` in the order given, a later file's value of a step winning."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    scalars: dict[str, dict[int, float]] = {tag: {} for tag in tags}
    for path in files:
        events = EventAccumulator(str(path), size_guidance={"scalars": 0})
        events.Reload()
        for tag in tags & set(events.Tags()["scalars"]):
            scalars[tag].update({event.step: event.value for event in events.Scalars(tag)})
    return scalars


def extract(run_dir: Path) -> tuple[str, np.ndarray, dict[str, np.ndarray]]:
    """The side (``"theirs"`` or ``"ours"``), the env steps and each column's values (NaN where a step has none) of
    every value the run's logger wrote in ``run_dir``.

    A resumed run writes one tensorboard file per start, and a start that was killed after its last checkpoint logged
    steps that the next start repeats; the later file's value of a step wins.
    """
    files = sorted(run_dir.rglob("events.out.tfevents.*"), key=lambda path: path.stat().st_mtime)
    if not files:
        raise FileNotFoundError(f"{run_dir} holds no tensorboard files (events.out.tfevents.*): is it the authors' "
                                "run folder (its hydra.run.dir) or one of our seed folders (with tb/)?")
    wanted = {THEIR_STEPS} | {tag for pair in TAGS.values() for tag in pair if tag is not None}
    scalars = read_scalars(files, wanted)
    side = "theirs" if scalars[THEIR_STEPS] else "ours"
    tags = {name: pair[0 if side == "theirs" else 1] for name, pair in TAGS.items()}
    columns = {name: scalars[tag] for name, tag in tags.items() if tag is not None and scalars[tag]}
    if not columns or (side == "theirs" and "train_accuracy_final" not in columns):
        raise ValueError(f"{run_dir}: none of {sorted(wanted)} was logged (or no training accuracy, for the "
                         "authors' run); did the run reach its first training episodes and updates?")
    logger_steps = np.array(sorted(set().union(*columns.values())))
    values = {name: np.array([column.get(step, np.nan) for step in logger_steps]) for name, column in columns.items()}
    if side == "ours":
        return side, logger_steps.astype(float), values
    # Their logger writes the env-step axis at every logger step; interpolate for a value logged between two.
    axis = np.array(sorted(scalars[THEIR_STEPS]))
    env_steps = np.interp(logger_steps, axis, [scalars[THEIR_STEPS][step] for step in axis])
    return side, env_steps, values


def write_extract(run_dir: Path, out: Path) -> None:
    side, steps, values = extract(run_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    temporary = out.with_name(out.name + ".tmp")
    with temporary.open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(["step", *values])
        for i, step in enumerate(steps):
            writer.writerow([int(step), *("" if np.isnan(column[i]) else f"{column[i]:.6g}" for column in values.values())])
    os.replace(temporary, out)
    print(f"wrote {out}: {side}, {len(steps)} logged steps to env step {int(steps[-1]):,} ({', '.join(values)})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    extract_command = commands.add_parser(
        "extract", help="a run's tensorboard files (the authors' or ours) -> a CSV of its accuracy and signals",
        formatter_class=HelpFormatter)
    extract_command.add_argument("run_dir", type=Path,
                                 help="the authors' run folder (its hydra.run.dir) or one of our seed folders")
    extract_command.add_argument("--out", type=Path, required=True, help="the CSV to write (step, then one column "
                                 "per logged value: train_accuracy_final for theirs, " + ", ".join(SIGNALS) + ")")
    show = commands.add_parser("report", help="print a results folder's comparison and draw its plots",
                               formatter_class=HelpFormatter)
    show.add_argument("folder", type=Path, help="a benchmarks/results/ folder whose results.json names 'theirs'")
    show.add_argument("--paper-curves", type=Path, default=default_paper_curves(),
                      help="the paper's apple_paper_curves folder")
    show.add_argument("--window", type=int, default=WINDOW, help="env steps per window")
    show.add_argument("--threshold", type=float, default=THRESHOLD, help="the accuracy that counts as take-off")
    args = parser.parse_args()
    if args.command == "extract":
        write_extract(args.run_dir, args.out)
    else:
        print("\n".join(report(args.folder, PaperCurves(args.paper_curves), args.window, args.threshold)))


if __name__ == "__main__":
    main()
