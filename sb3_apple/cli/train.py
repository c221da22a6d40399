"""Train one APPLE run with periodic evaluation and atomic checkpoints; restarting the command resumes it.

    sb3-apple train --method crossq --env CircleSquare-v0 --steps 100000 --schedule-steps 250000 \
        --seed 0 --out runs/circle_square_crossq_s0

Writes ``<out>/curve.csv`` (one row per evaluation: the evaluation metrics on the ``-test`` env when one exists, and
``train_*``, the same metrics over the last 100 training episodes), the checkpoint ``<out>/checkpoint.json`` and the
model and replay buffer (off-policy methods) that it names, TensorBoard logs under ``<out>/tb``, and ``<out>/done``
(the env steps reached) when the run has reached ``--steps``; a later command with more ``--steps`` continues it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sb3_apple.cli.common import HelpFormatter, add_run_arguments, parse_overrides
from sb3_apple.experiments.methods import METHODS
from sb3_apple.experiments.training import train_run


def main(argv: list[str] | None = None, prog: str | None = None) -> None:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--method", choices=sorted(METHODS), default="crossq", help="the paper's method name")
    parser.add_argument("--env", default="CircleSquare-v0", help="env id to train on")
    parser.add_argument("--steps", type=int, required=True, help="env steps to train for (in total)")
    parser.add_argument("--schedule-steps", type=int, default=None, help="horizon of the UTD/LR schedules (default: --steps)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the model, its envs and its evaluations")
    parser.add_argument("--out", type=Path, required=True, help="run folder (re-running the command resumes it)")
    add_run_arguments(parser)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the updates are too small to gain)")
    args = parser.parse_args(argv)
    train_run(
        args.method, args.env, args.steps, args.out, args.seed, args.schedule_steps, args.eval_every,
        args.eval_episodes, args.checkpoint_every, parse_overrides(args.override), parse_overrides(args.env_kwargs),
        args.threads,
    )


if __name__ == "__main__":
    main()
