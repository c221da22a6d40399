"""How far each method's schedule has let its predictor move: the summed learning rate of its prediction steps.

    python benchmarks/learning_rate_budget.py --env TactileMNIST-v0 --methods sac crossq rand_act \\
        --schedule-steps 5000000 --at 250000 500000 1000000 --reach 55
    python benchmarks/learning_rate_budget.py --env TactileMNIST-v0 --runs runs/TactileMNIST-v0/runs/*/seed_0

The predictor (backbone and prediction head) is stepped by the actor's optimizer, and Adam moves a weight by about
its learning rate per step, so the sum of the rates of all its steps so far says how much optimisation a run has
had. Schedules differ by orders of magnitude here: SAC-ViT warms its rates up from 0 over 15% of the run's updates,
CrossQ's (which APPLE-RND runs) are constant. When one run's predictor sits at the uniform prediction where
another's has left it, this tells whether the first has simply not yet been given the summed rate at which the
second left it (set it beside `predictor_probe.py`, which steps a predictor alone at a constant rate).

Prints, for every method, the critic updates and the summed prediction rate that its preset's schedules give at
each ``--at`` step (and the step at which the summed rate reaches ``--reach``); with ``--runs``, the same read from
each run's tensorboard files (``train/learning_rate_actor`` times ``train/utd``, integrated over env steps), at every
``--every`` env steps.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

if not __package__:  # run as a script: its package, for the sibling module below
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.take_off import read_scalars
from sb3_apple.cli.common import HelpFormatter
from sb3_apple.common.off_policy import observation_has_vision
from sb3_apple.common.presets import ApplePreset, get_preset
from sb3_apple.common.schedules import summed_learning_rate, updates_made
from sb3_apple.experiments.methods import METHODS


def method_preset(method: str, has_vision: bool) -> ApplePreset:
    """The preset that ``method`` trains with on an env with (or without) images."""
    spec = METHODS[method]
    family = getattr(spec.algorithm, "algorithm_name", None)
    if family is None:
        raise SystemExit(f"{method} is not an off-policy APPLE method (it has no UTD and rate schedule of a preset).")
    return get_preset(family, has_vision, spec.kwargs.get("backbone", "transformer"))


def step_reaching(preset: ApplePreset, target: float, horizon: int) -> float | None:
    """The env step at which the summed prediction rate reaches ``target`` (bisection), or None past the horizon."""
    if summed_learning_rate(preset, horizon, horizon) < target:
        return None
    low, high = 0.0, float(horizon)
    while high - low > 500:
        middle = 0.5 * (low + high)
        low, high = (middle, high) if summed_learning_rate(preset, middle, horizon) < target else (low, middle)
    return high


def measured_budget(run_dir: Path, every: int) -> list[tuple[int, float, float]]:
    """``(env step, critic updates, summed prediction rate)`` every ``every`` env steps of a run's logs."""
    files = sorted(run_dir.rglob("events.out.tfevents.*"), key=lambda path: path.stat().st_mtime)
    scalars = read_scalars(files, {"train/learning_rate_actor", "train/utd"})
    rates, utds = scalars["train/learning_rate_actor"], scalars["train/utd"]
    if not rates or not utds:
        raise SystemExit(f"{run_dir}: no train/learning_rate_actor or train/utd in its tensorboard files "
                         "(pass a seed folder of `sb3-apple train` or `reproduce`, one that has made updates).")
    steps = np.array(sorted(rates), dtype=float)
    rate = np.array([rates[int(step)] for step in steps])
    utd_steps = np.array(sorted(utds), dtype=float)
    utd = np.interp(steps, utd_steps, [utds[int(step)] for step in utd_steps])
    widths = np.diff(steps, prepend=steps[0])
    updates, summed = np.cumsum(widths * utd), np.cumsum(widths * utd * rate)
    return [(step, float(np.interp(step, steps, updates)), float(np.interp(step, steps, summed)))
            for step in range(every, int(steps[-1]) + 1, every)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--env", default="TactileMNIST-v0", help="the env, for whether the presets are the vision ones")
    parser.add_argument("--methods", nargs="+", default=["sac", "crossq", "rand_act"], choices=sorted(METHODS))
    parser.add_argument("--schedule-steps", type=int, default=5_000_000, help="the schedules' horizon in env steps")
    parser.add_argument("--at", type=int, nargs="+", default=[250_000, 500_000, 1_000_000], help="env steps to print")
    parser.add_argument("--reach", type=float, help="also print the env step at which the summed rate reaches this")
    parser.add_argument("--runs", type=Path, nargs="*", default=[], help="seed folders whose logged rates to sum")
    parser.add_argument("--every", type=int, default=25_000, help="env steps between the rows of a run's sums")
    args = parser.parse_args()

    env = gym.make(args.env)
    has_vision = observation_has_vision(env.observation_space)
    env.close()
    horizon = args.schedule_steps
    print(f"{args.env} ({'vision' if has_vision else 'no vision'} presets), schedules over {horizon:,} env steps")
    for method in args.methods:
        preset = method_preset(method, has_vision)
        cells = [f"{step:,}: {updates_made(preset, step, horizon):,.0f} updates, "
                 f"summed rate {summed_learning_rate(preset, step, horizon):.2f}" for step in args.at]
        print(f"{method:>14}  " + "; ".join(cells))
        if args.reach is not None:
            reached = step_reaching(preset, args.reach, horizon)
            print(f"{'':>14}  summed rate {args.reach:g} at "
                  + (f"{reached:,.0f} env steps" if reached is not None else "no step of the schedule"))
    for run_dir in args.runs:
        rows = measured_budget(run_dir, args.every)
        print(f"{run_dir} (logged):")
        for step, updates, summed in rows:
            print(f"{step:>14,}  {updates:,.0f} updates, summed rate {summed:.2f}")


if __name__ == "__main__":
    main()
