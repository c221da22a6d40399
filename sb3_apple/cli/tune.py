"""Hyperparameter search with Optuna over the preset fields, for any method and registered env id.

    sb3-apple tune --method crossq --env CircleSquare-v0 --steps 30000 --trials 24 --jobs 2 \
        --out runs/tune_crossq

The paper tuned its hyperparameters with HEBO and released none of that machinery. This is the search RL Zoo runs:
Optuna's TPE sampler and a median pruner on the evaluation curve (a trial whose best evaluation so far is below the
median of the earlier trials' best up to the same step is stopped). The objective is the last evaluation of the trial's run
(``accuracy_final`` on the ``-test`` env for classification tasks, ``error_final``, minimized, for the others), under the same
schedules as a full run of ``--steps`` steps.

The study lives in ``<out>/study.db`` (SQLite): re-running the command continues it, ``--jobs`` processes work on it
at once, and commands on other machines that reach the same file do too (Optuna's own way to run in parallel). At
the end it prints the best trial's preset as keyword arguments for the algorithm and writes ``<out>/study.png``
(the objective of every trial, and the best so far).
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from apple_envs import CrossEntropyLoss
from sb3_apple.cli.common import HelpFormatter, parse_overrides
from sb3_apple.common.callbacks import AppleEvalCallback
from sb3_apple.experiments.methods import METHODS

try:
    import optuna
except ImportError:  # an extra, as RL Zoo keeps it
    raise SystemExit("sb3-apple tune needs Optuna: pip install 'sb3-apple[tune]'") from None

# The searched preset fields: (kind, low, high) for floats ("log": log-uniform) or ("choice", values)
SEARCH_SPACE: dict[str, tuple] = {
    "actor_learning_rate": ("log", 1e-5, 1e-3),
    "critic_learning_rate": ("log", 1e-5, 1e-3),
    "final_utd": ("float", 0.5, 4.0),
    "utd_ramp_fraction": ("float", 0.1, 0.9),
    "batch_size": ("choice", [4, 8, 16, 32]),
    "policy_delay": ("choice", [1, 2, 4]),
    "gamma": ("choice", [0.9, 0.95, 0.99]),
}


def sample_preset(trial: optuna.Trial, fixed: dict[str, Any]) -> dict[str, Any]:
    """The trial's preset: the fields of ``fixed`` as given, the rest of :data:`SEARCH_SPACE` sampled."""
    params = dict(fixed)
    for name, (kind, *bounds) in SEARCH_SPACE.items():
        if name in fixed:
            continue
        if kind == "choice":
            params[name] = trial.suggest_categorical(name, bounds[0])
        else:
            params[name] = trial.suggest_float(name, bounds[0], bounds[1], log=kind == "log")
    return params


class PruningEvalCallback(AppleEvalCallback):
    """Evaluations that report the objective to the trial, and stop the run when the pruner says so."""

    def __init__(self, trial: optuna.Trial, metric: str, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.trial, self.metric = trial, metric
        self.pruned = False
        self.objective: float | None = None

    def evaluate(self) -> dict[str, float]:
        results = super().evaluate()
        self.objective = results[self.metric]
        self.trial.report(self.objective, self.num_timesteps)
        self.pruned = self.trial.should_prune()
        return results

    def _on_step(self) -> bool:
        return super()._on_step() and not self.pruned


def objective(trial: optuna.Trial, args: argparse.Namespace) -> float:
    method = METHODS[args.method]
    model = method.algorithm(
        method.train_env(args.env) if method.train_env else args.env,
        schedule_horizon=args.steps,
        seed=args.seed + trial.number,
        **method.kwargs,
        **sample_preset(trial, parse_overrides(args.override)),
    )
    metric, _ = objective_metric(args.env)
    evaluation = PruningEvalCallback(trial, metric, args.env, args.eval_every, args.eval_episodes, n_envs=8)
    model.learn(args.steps, callback=evaluation)
    model.env.close()
    if evaluation.pruned:
        raise optuna.TrialPruned()
    if evaluation.objective is None:
        raise ValueError(f"--steps {args.steps} ends before the first evaluation at --eval-every {args.eval_every}.")
    return evaluation.objective


def make_study(args: argparse.Namespace, direction: str) -> optuna.Study:
    return optuna.create_study(
        study_name=f"{args.method}-{args.env}-{args.steps}",
        storage=f"sqlite:///{args.out / 'study.db'}",
        load_if_exists=True,
        direction=direction,
        sampler=optuna.samplers.TPESampler(n_startup_trials=args.startup_trials, seed=args.seed),
        pruner=optuna.pruners.MedianPruner(n_startup_trials=args.startup_trials, n_warmup_steps=args.steps // 3),
    )


def objective_metric(env_id: str) -> tuple[str, str]:
    """What a trial is scored on: accuracy on classification tasks, the error on the others."""
    env = gym.make(env_id)
    try:
        classification = isinstance(getattr(env.unwrapped, "loss_fn", None), CrossEntropyLoss)
    finally:
        env.close()
    return ("accuracy_final", "maximize") if classification else ("error_final", "minimize")


def work(args: argparse.Namespace, direction: str, trials: int) -> None:
    """One process's share of the trials, on the shared study (trials that fail are recorded as failed)."""
    import torch

    torch.set_num_threads(1)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    make_study(args, direction).optimize(lambda trial: objective(trial, args), n_trials=trials,
                                         catch=(FloatingPointError,))


def plot(study: optuna.Study, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    pruned = [t for t in study.trials if t.state == optuna.trial.TrialState.PRUNED]
    figure, axis = plt.subplots(figsize=(6, 4))
    axis.scatter([t.number for t in done], [t.value for t in done], label="complete")
    axis.scatter([t.number for t in pruned], [t.intermediate_values[max(t.intermediate_values)] if t.intermediate_values
                                               else np.nan for t in pruned], marker="x", label="pruned (last report)")
    if done:
        best = np.maximum.accumulate if study.direction == optuna.study.StudyDirection.MAXIMIZE else np.minimum.accumulate
        order = sorted(done, key=lambda t: t.number)
        axis.step([t.number for t in order], best([t.value for t in order]), where="post", label="best so far")
    axis.set_xlabel("trial")
    axis.set_ylabel("objective")
    axis.set_title(study.study_name)
    axis.grid(alpha=0.3)
    axis.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def main(argv: list[str] | None = None, prog: str | None = None) -> None:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--method", choices=sorted(METHODS), default="crossq", help="the paper's method name")
    parser.add_argument("--env", default="CircleSquare-v0", help="env id (evaluated on its -test split if any)")
    parser.add_argument("--steps", type=int, required=True, help="env steps per trial (the schedules' horizon too)")
    parser.add_argument("--trials", type=int, default=20, help="trials to add to the study, over all --jobs")
    parser.add_argument("--jobs", type=int, default=1, help="processes working on the study at once")
    parser.add_argument("--startup-trials", type=int, default=5, help="random trials before TPE, and before pruning")
    parser.add_argument("--eval-every", type=int, default=5000, help="env steps between evaluations (pruning points)")
    parser.add_argument("--eval-episodes", type=int, default=100, help="episodes per evaluation")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sampler; trial i trains with seed + i")
    parser.add_argument("--override", nargs="*", default=[],
                        help="preset fields fixed for every trial (and left out of the search), e.g. learning_starts=1000")
    parser.add_argument("--out", type=Path, required=True, help="study folder (re-running the command continues it)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    _, direction = objective_metric(args.env)
    make_study(args, direction)  # created once, before the workers open it
    shares = [len(part) for part in np.array_split(np.arange(args.trials), args.jobs) if len(part)]
    if len(shares) > 1:
        with ProcessPoolExecutor(max_workers=len(shares)) as pool:
            list(pool.map(work, [args] * len(shares), [direction] * len(shares), shares))
    else:
        work(args, direction, args.trials)

    study = make_study(args, direction)
    states = [t.state.name.lower() for t in study.trials]
    print(f"{study.study_name}: {len(states)} trials ({', '.join(f'{states.count(s)} {s}' for s in sorted(set(states)))})")
    plot(study, args.out / "study.png")
    if any(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials):
        best = study.best_trial
        print(f"best: trial {best.number}, objective {best.value:.4f}")
        preset = {**best.params, **parse_overrides(args.override)}  # the fixed fields belong to the preset too
        print(f"{METHODS[args.method].algorithm.__name__}({args.env!r}, "
              + ", ".join(f"{name}={value!r}" for name, value in preset.items()) + ")")
    print(f"wrote {args.out / 'study.png'}")


if __name__ == "__main__":
    main()
