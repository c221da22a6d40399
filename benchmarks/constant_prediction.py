"""What a prediction that ignores every touch scores on the very episodes that a run's evaluations drew.

    python benchmarks/constant_prediction.py --env TactileMNISTVolume-v0 \
        --curve runs/TactileMNISTVolume-v0/runs/sac/seed_0/curve.csv

A run's evaluation at env step ``s`` resets its envs with ``episode_seed(run_seed, s)``, so each row of its
``curve.csv`` is measured on episodes of its own, and the rows' objects differ. On TactileMNISTVolume-test-v0 the
error of predicting the training digits' mean volume moves by 0.2 cm^3 from one such set of 200 episodes to the next,
as much as a policy gains over many thousand steps, so a row can be read only beside the same episodes' baseline.

For each evaluation step this replays those episodes (which object an episode shows does not depend on the actions;
the actions are uniform random) with a constant prediction: zeros, i.e. the uniform class distribution for
classification and the training targets' mean for a z-scored regression target such as the volume (what a predictor
that has learnt nothing from its touches converges to under its squared error); and, for a scalar target, the
episodes' median target, the best constant in hindsight for an absolute error. Prints each, beside the run's row;
``--out`` writes them into a CSV (``seed``, ``step``, the zeros' ``<metric>_final`` and the median's
``median_<metric>_final``; its rows of other run seeds are kept), which ``results_page.py`` reads as
``<results folder>/<env>/constant_prediction.csv``.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from sb3_apple.cli.common import HelpFormatter
from sb3_apple.common.evaluation import evaluation_env_id
from sb3_apple.common.metrics import record_episode_metrics, summarize_episode_metrics
from sb3_apple.common.utils import episode_seed
from sb3_apple.common.vec_env import ActivePerceptionVecEnv, make_active_perception_vec_env


def constant_prediction_metrics(
    env: ActivePerceptionVecEnv, seed: int, episodes: int, prediction: np.ndarray | None = None
) -> tuple[dict[str, float], np.ndarray]:
    """Run ``episodes`` episodes from ``env.seed(seed)`` with uniform random actions and the constant ``prediction``
    (zeros if None); return their summarized metrics (as the evaluation summarizes them) and each episode's target."""
    shape = env.prediction_space.shape
    constant = np.zeros(shape, dtype=np.float32) if prediction is None else np.asarray(prediction, dtype=np.float32)
    generator = np.random.default_rng(seed)
    env.seed(seed)
    env.reset()
    running: list[list[dict[str, float]]] = [[] for _ in range(env.num_envs)]
    finished: list[dict[str, np.ndarray]] = []
    targets: list[np.ndarray] = []
    space = env.action_space
    predictions = np.broadcast_to(constant, (env.num_envs, *shape)).copy()
    while len(finished) < episodes:
        actions = generator.uniform(space.low, space.high, (env.num_envs, *space.shape)).astype(np.float32)
        _, _, dones, infos = env.step({"action": actions, "prediction": predictions})
        record_episode_metrics(running, finished, infos, dones)
        targets += [np.asarray(infos[i]["target"]) for i in np.flatnonzero(dones)]
    return summarize_episode_metrics(finished[:episodes]), np.array(targets[:episodes])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--env", default="TactileMNISTVolume-v0", help="env id (run on its -test split if any)")
    parser.add_argument("--curve", type=Path, help="a run's curve.csv: its evaluation steps and its rows")
    parser.add_argument("--steps", type=int, nargs="*", default=[], help="evaluation steps (without --curve)")
    parser.add_argument("--seed", type=int, default=0, help="the run's seed")
    parser.add_argument("--episodes", type=int, default=200, help="episodes per evaluation (the run's)")
    parser.add_argument("--n-envs", type=int, default=16, help="evaluation envs (the run's: 16 by default)")
    parser.add_argument("--out", type=Path, help="write the constants' final metrics to this CSV")
    args = parser.parse_args()
    rows = list(csv.DictReader(args.curve.open())) if args.curve else []
    steps = [int(row["step"]) for row in rows] or args.steps
    if not steps:
        raise SystemExit("Give the evaluation steps: --curve <a run's curve.csv> or --steps 25000 50000 ...")

    env_id = evaluation_env_id(args.env)
    env = make_active_perception_vec_env(env_id, args.n_envs)
    scalar = env.prediction_space.shape == (1,)
    print(f"{env_id}, {args.episodes} episodes per evaluation, run seed {args.seed}: final metrics")
    table = []
    for index, step in enumerate(steps):
        seed = episode_seed(args.seed, step)
        zero, targets = constant_prediction_metrics(env, seed, args.episodes)
        finals = {k: v for k, v in zero.items() if k.endswith("_final")}
        record = {"seed": args.seed, "step": step, **finals}
        line = f"{step:>8}  zeros: " + ", ".join(f"{k} {v:.4f}" for k, v in finals.items())
        if scalar:
            median, _ = constant_prediction_metrics(env, seed, args.episodes, np.median(targets, axis=0))
            medians = {f"median_{k}": v for k, v in median.items() if k.endswith("_final")}
            record.update(medians)
            line += "  median target: " + ", ".join(f"{k[len('median_'):]} {v:.4f}" for k, v in medians.items())
        table.append(record)
        if rows:
            line += "  run: " + ", ".join(f"{k} {float(v):.4f}" for k, v in rows[index].items()
                                           if k.endswith("_final") and not k.startswith("train_"))
        print(line, flush=True)
    env.close()
    if args.out:
        # The rows of the other run seeds stay: the results page averages a step's rows over the seeds.
        kept = [r for r in csv.DictReader(args.out.open()) if int(r["seed"]) != args.seed] if args.out.exists() else []
        args.out.parent.mkdir(parents=True, exist_ok=True)
        with args.out.open("w", newline="") as file:
            writer = csv.DictWriter(file, fieldnames=list(table[0]))
            writer.writeheader()
            writer.writerows(kept)
            writer.writerows({k: f"{v:.6g}" if isinstance(v, float) else v for k, v in r.items()} for r in table)


if __name__ == "__main__":
    main()
