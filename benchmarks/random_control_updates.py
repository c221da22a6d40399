"""Both APPLE-SAC updates on data of one distribution: ours and the authors', with every control action uniformly
random for the whole run (the warm-up's actions, kept after ``learning_starts``), while the critic, actor,
temperature and predictor update as usual.

In a normal run the data each update learns from comes from its own policy, so a difference in the updates' signals
(critic loss, Q, prediction loss) can come from the update or from the data its policy collected. Here the data of
both sides are draws from one distribution, uniformly random touches, so what differs between the two sides'
signals is the update alone (and the frameworks' numerics).

    # ours, one seed (TensorBoard files under --out)
    python benchmarks/random_control_updates.py ours --seed 0 --steps 12500 --out ~/runs/random_control/ours_0
    # the authors' SAC through their unchanged main.py (run with their venv, as shared/reference/jax_bench says);
    # the arguments after -- are their hydra overrides
    APPLE_REF_SRC=~/ref/apple_src python benchmarks/random_control_updates.py theirs --seed 0 --steps 12500 \\
        --out ~/runs/random_control/theirs_0 -- +experiments/dense/sac=sac wandb=false env_id=CircleSquare-v0 \\
        eval_env_id=null use_eval_env=false
    # either side's signals, in the same columns, then both sides' window means side by side
    python benchmarks/take_off.py extract ~/runs/random_control/ours_0 --out ours_0.csv
    python benchmarks/random_control_updates.py compare --ours ours_*.csv --theirs theirs_*.csv

``--frozen-critic`` leaves the critics as built (the actor, temperature and predictor train) and
``--predictor-only`` trains the prediction loss alone (APPLE-RND on APPLE-SAC's configuration), on both sides, to
tell which part of the update a difference comes from.

Both run on the 250K schedule of the issue-27 runs (the UTD ramp and learning rates of a 250K-step run).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

# jax's int32 step counter: the largest step the comparison can hold.
NEVER = 2**31 - 1


def ours(seed: int, steps: int, out: Path, predictor_only: bool, frozen_critic: bool, no_dropout: bool) -> None:
    import torch

    from sb3_apple import AppleRandomActionsSAC, AppleSAC

    torch.set_num_threads(1)
    algorithm = AppleRandomActionsSAC if predictor_only else AppleSAC
    model = algorithm("CircleSquare-v0", seed=seed, schedule_horizon=250_000, tensorboard_log=str(out),
                      transformer_kwargs={"dropout": 0.0} if no_dropout else None)
    model.trains_critic = not (predictor_only or frozen_critic)
    sample_action = model._sample_action
    # SB3 draws the warm-up's uniform actions while num_timesteps < learning_starts: it never ends here.
    model._sample_action = (  # type: ignore[method-assign]  # on this one instance
        lambda learning_starts, action_noise=None, n_envs=1: sample_action(NEVER, action_noise, n_envs)
    )
    model.learn(steps, log_interval=1, tb_log_name=f"sac_seed{seed}")


def theirs(
    seed: int, steps: int, out: Path, predictor_only: bool, frozen_critic: bool, no_dropout: bool, overrides: list[str]
) -> None:
    """Their main.py, unchanged, with ``learning_starts`` read as never while the env step picks its action (the
    comparison is traced once, so the patch decides the compiled step)."""
    source = os.path.join(os.environ["APPLE_REF_SRC"], "python")
    sys.path.insert(0, source)
    from algorithm import base_algorithm  # the authors' module

    algorithm_class = base_algorithm.BaseAlgorithm
    learning_starts, step_env = algorithm_class.learning_starts, algorithm_class._step_env
    picking_action = [False]

    def patched_learning_starts(self):
        if not picking_action[0]:
            return learning_starts.fget(self)
        print("random_control_updates: the env step reads learning_starts as never (uniform actions throughout)",
              file=sys.stderr)
        return NEVER

    def patched_step_env(self, *args, **kwargs):
        picking_action[0] = True
        try:
            return step_env(self, *args, **kwargs)
        finally:
            picking_action[0] = False

    if no_dropout:  # their block and position dropouts are fixed at 0.1 in their code; the attention's is a setting
        import flax.linen

        flax.linen.Dropout.__call__ = lambda self, inputs, deterministic=None, rng=None: inputs
        overrides = [*overrides, "algorithm.agent.transformer.attention_dropout_rate=0.0"]
    algorithm_class.learning_starts = property(patched_learning_starts)
    algorithm_class._step_env = patched_step_env
    import runpy

    sys.argv = [os.path.join(source, "main.py"), *overrides, f"seed={seed}", "algorithm.total_env_steps=250000",
                f"algorithm.env_steps={steps}", f"hydra.run.dir={out}", "algorithm.save_checkpoints=false"]
    if predictor_only or frozen_critic:  # their random_act's switches, on the SAC config
        sys.argv.append("algorithm.disable_critic_update=true")
    if predictor_only:
        sys.argv.append("algorithm.a_coef=0")
    runpy.run_path(sys.argv[0], run_name="__main__")


def compare(ours: list[Path], theirs: list[Path], width: int) -> None:
    """A table of each signal's mean +- std over seeds per ``width`` env steps, ours beside theirs (the CSVs of
    ``take_off.py extract``)."""
    import numpy as np

    from sb3_apple.experiments.paper import read_columns
    from sb3_apple.experiments.take_off import SIGNALS, spread_signal, window_means

    sides = {"ours": [read_columns(path) for path in ours], "theirs": [read_columns(path) for path in theirs]}
    last = max(curve["step"][-1] for curves in sides.values() for curve in curves)
    ends = np.arange(width, int(last) + width, width)  # to the window that holds the last step
    names = [name for name in SIGNALS if all(name in curve for curves in sides.values() for curve in curves)]
    rows = {side: {name: np.array([window_means(curve, name, ends, width) for curve in curves]) for name in names}
            for side, curves in sides.items()}
    print("| env steps | " + " | ".join(f"{SIGNALS[name]}, {side}" for name in names for side in sides) + " |")
    print("|---" * (1 + 2 * len(names)) + "|")
    for i, end in enumerate(ends):
        cells = [spread_signal(rows[side][name][:, i]) for name in names for side in sides]
        if any(cell != "-" for cell in cells):
            print(f"| {end / 1000:g}K | " + " | ".join(cells) + " |")


def main() -> None:
    if sys.argv[1:2] == ["compare"]:
        compare_parser = argparse.ArgumentParser(prog="random_control_updates.py compare",
                                                 description=compare.__doc__)
        compare_parser.add_argument("compare")
        compare_parser.add_argument("--ours", type=Path, nargs="+", required=True)
        compare_parser.add_argument("--theirs", type=Path, nargs="+", required=True)
        compare_parser.add_argument("--window", type=int, default=500, help="env steps per row")
        compare_args = compare_parser.parse_args()
        compare(compare_args.ours, compare_args.theirs, compare_args.window)
        return
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("side", choices=["ours", "theirs"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=12_500, help="env steps (learning starts at 5,000)")
    parser.add_argument("--predictor-only", action="store_true",
                        help="no critic update and no actor loss: only the prediction loss trains (APPLE-RND on "
                             "APPLE-SAC's configuration: ours AppleRandomActionsSAC, theirs disable_critic_update and "
                             "a_coef 0)")
    parser.add_argument("--frozen-critic", action="store_true",
                        help="no critic update: the actor (on the untrained critics), the temperature and the "
                             "predictor train (theirs disable_critic_update)")
    parser.add_argument("--no-dropout", action="store_true", help="every dropout of the backbone off")
    parser.add_argument("--out", type=Path, required=True, help="folder for the run's TensorBoard files")
    # theirs: the authors' hydra overrides follow "--" (split off here: they may start with "+")
    argv = sys.argv[1:]
    split = argv.index("--") if "--" in argv else len(argv)
    args, overrides = parser.parse_args(argv[:split]), argv[split + 1 :]
    if args.side == "ours":
        if overrides:
            parser.error(f"ours takes no hydra overrides, got {overrides}")
        ours(args.seed, args.steps, args.out, args.predictor_only, args.frozen_critic, args.no_dropout)
    elif "APPLE_REF_SRC" not in os.environ:
        parser.error("theirs needs APPLE_REF_SRC, the authors' checkout (shared/reference/jax_bench/README.md)")
    else:
        theirs(args.seed, args.steps, args.out, args.predictor_only, args.frozen_critic, args.no_dropout, overrides)


if __name__ == "__main__":
    main()
