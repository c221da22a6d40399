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

``--save-initial-weights W.npz`` writes a side's initial weights in the Flax agent's layout (``param/<path>`` keys,
as ``init_statistics.py theirs-weights``), and ``--initial-weights W.npz`` starts a side from such a file instead of
its own draw (targets included), so that either code can start from the other's initialisation:

    APPLE_REF_SRC=~/ref/apple_src python benchmarks/random_control_updates.py theirs --seed 2 --steps 8000 \
        --save-initial-weights their_init_2.npz --out ~/runs/random_control/theirs_2 -- +experiments/dense/sac=sac ...
    python benchmarks/random_control_updates.py ours --initial-weights their_init_2.npz --steps 8000 \
        --out ~/runs/random_control/ours_from_their_init_2

Both run on the 250K schedule of the issue-27 runs (the UTD ramp and learning rates of a 250K-step run).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

if not __package__:  # run as a script: its package, for the sibling module below
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks import init_statistics

# jax's int32 step counter: the largest step the comparison can hold.
NEVER = 2**31 - 1


def ours(seed: int, steps: int, out: Path, predictor_only: bool, frozen_critic: bool, no_dropout: bool,
         initial_weights: Path | None = None, save_initial_weights: Path | None = None):
    """Our AppleSAC with random control for ``steps`` env steps; returns the model."""
    import numpy as np
    import torch

    from sb3_apple import AppleRandomActionsSAC, AppleSAC

    torch.set_num_threads(1)
    algorithm = AppleRandomActionsSAC if predictor_only else AppleSAC
    model = algorithm("CircleSquare-v0", seed=seed, schedule_horizon=250_000, tensorboard_log=str(out),
                      transformer_kwargs={"dropout": 0.0} if no_dropout else None)
    if initial_weights is not None:
        policy = model.policy
        init_statistics.load_their_weights(policy, np.load(initial_weights))
        policy.backbone_target.load_state_dict(policy.backbone.state_dict())
        policy.critics_target.load_state_dict(policy.critics.state_dict())
    if save_initial_weights is not None:
        np.savez(save_initial_weights, **init_statistics.our_weights_in_flax_layout(model.policy))
    model.trains_critic = not (predictor_only or frozen_critic)
    sample_action = model._sample_action
    # SB3 draws the warm-up's uniform actions while num_timesteps < learning_starts: it never ends here.
    model._sample_action = (  # type: ignore[method-assign]  # on this one instance
        lambda learning_starts, action_noise=None, n_envs=1: sample_action(NEVER, action_noise, n_envs)
    )
    model.learn(steps, log_interval=1, tb_log_name=f"sac_seed{seed}")
    return model


def _their_initial_weights(initial_weights: Path | None, save_initial_weights: Path | None) -> None:
    """Wraps Flax's ``Module.init`` so that the authors' agent (the one module whose parameters hold both an actor
    head and a Q-function) starts from ``initial_weights`` and/or writes its initial parameters to
    ``save_initial_weights``. Their run takes its first agent state, and its targets, from that one ``init`` call
    (``BaseAlgorithm._mk_initial_state``)."""
    if initial_weights is None and save_initial_weights is None:
        return
    import flax
    import jax
    import jax.numpy as jnp
    import numpy as np

    weights = None if initial_weights is None else dict(np.load(initial_weights))
    module_init = flax.linen.Module.init

    def init(self, *args, **kwargs):
        variables = module_init(self, *args, **kwargs)
        params = variables.get("params", {}) if hasattr(variables, "get") else {}
        if not {"actor_head", "q_function"} <= set(params):
            return variables
        if weights is not None:
            used = set()

            def replace(path, leaf):
                key = "param/" + "/".join(str(entry.key) for entry in path)
                if key not in weights:
                    if key.endswith("input_dims_dummy"):  # holds a shape, not a weight
                        return leaf
                    raise ValueError(f"{initial_weights} lacks {key!r}")
                if weights[key].shape != leaf.shape:
                    raise ValueError(f"{initial_weights}: {key!r} has shape {weights[key].shape}, not {leaf.shape}")
                used.add(key)
                return jnp.asarray(weights[key], dtype=leaf.dtype)

            params = jax.tree_util.tree_map_with_path(replace, params)
            if set(weights) - used:
                raise ValueError(f"{initial_weights} holds weights the authors' agent lacks: {sorted(set(weights) - used)}")
            variables = flax.core.copy(variables, add_or_replace={"params": params})
        if save_initial_weights is not None:
            jax.debug.callback(lambda tree: np.savez(save_initial_weights, **init_statistics.flatten_params(tree)),
                               variables["params"])
        return variables

    flax.linen.Module.init = init


def theirs(
    seed: int, steps: int, out: Path, predictor_only: bool, frozen_critic: bool, no_dropout: bool, overrides: list[str],
    initial_weights: Path | None = None, save_initial_weights: Path | None = None,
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
    _their_initial_weights(initial_weights, save_initial_weights)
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
    parser.add_argument("--initial-weights", type=Path,
                        help="start from these weights (Flax layout, as --save-initial-weights writes them) instead "
                             "of the side's own draw")
    parser.add_argument("--save-initial-weights", type=Path, help="write the side's initial weights here (.npz)")
    parser.add_argument("--out", type=Path, required=True, help="folder for the run's TensorBoard files")
    # theirs: the authors' hydra overrides follow "--" (split off here: they may start with "+")
    argv = sys.argv[1:]
    split = argv.index("--") if "--" in argv else len(argv)
    args, overrides = parser.parse_args(argv[:split]), argv[split + 1 :]
    if args.side == "ours":
        if overrides:
            parser.error(f"ours takes no hydra overrides, got {overrides}")
        ours(args.seed, args.steps, args.out, args.predictor_only, args.frozen_critic, args.no_dropout,
             args.initial_weights, args.save_initial_weights)
    elif "APPLE_REF_SRC" not in os.environ:
        parser.error("theirs needs APPLE_REF_SRC, the authors' checkout (shared/reference/jax_bench/README.md)")
    else:
        theirs(args.seed, args.steps, args.out, args.predictor_only, args.frozen_critic, args.no_dropout, overrides,
               args.initial_weights, args.save_initial_weights)


if __name__ == "__main__":
    main()
