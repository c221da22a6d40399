"""Accuracy and correct-class probability against the number of glances, for a saved model.

    sb3-apple glances --model runs/crossq.zip --env TactileMNIST-v0 --out runs/glances

Evaluates the model on the env's ``-test`` split (when one is registered), writes ``<out>.csv`` (glance, accuracy,
correct_label_prob) and ``<out>.png``, with the paper's final-policy curves (``eval_acc_vec.csv``,
``eval_clp_vec.csv``) dashed where the paper published them for this env.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from sb3_apple.cli.common import HelpFormatter
from sb3_apple.common.evaluation import evaluate_active_perception, evaluation_env_id
from sb3_apple.common.vec_env import make_active_perception_vec_env
from sb3_apple.experiments.methods import METHODS, method_of
from sb3_apple.experiments.paper import PaperCurves, default_paper_curves
from sb3_apple.loading import load_model

# The paper's per-glance curves of the final policy, by metric (looked up with the names reproduce.py uses)
PAPER_VEC_FILES = {"accuracy": "eval_acc_vec", "correct_label_prob": "eval_clp_vec"}


def glance_curves(model, env_id: str, num_episodes: int) -> dict[str, np.ndarray]:
    results = evaluate_active_perception(model, make_active_perception_vec_env(evaluation_env_id(env_id), 16),
                                         num_episodes)
    curves = {}
    for metric in PAPER_VEC_FILES:
        keys = sorted(k for k in results if k.startswith(f"{metric}_glance_"))
        if keys:
            curves[metric] = np.array([results[k] for k in keys])
    return curves


def main(argv: list[str] | None = None, prog: str | None = None) -> None:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--model", type=Path, required=True, help="a saved model (.zip)")
    parser.add_argument("--method", choices=sorted(METHODS), default=None,
                        help="the paper's method to draw beside it (default: the one the model's class runs, e.g. sac)")
    parser.add_argument("--env", default="TactileMNIST-v0", help="env id (evaluated on its -test split if any)")
    parser.add_argument("--episodes", type=int, default=500, help="evaluation episodes")
    parser.add_argument("--out", type=Path, required=True, help="path without suffix")
    parser.add_argument("--paper-curves", type=Path, default=default_paper_curves(),
                        help="the paper's apple_paper_curves folder, drawn dashed (default: "
                             "shared/reference/apple_paper_curves beside this checkout, if it is there)")
    args = parser.parse_args(argv)
    paper_curves = PaperCurves(args.paper_curves)
    if paper_curves.folder is None:
        print("The paper's curves are not at hand (pass --paper-curves): only ours are drawn.")

    model = load_model(args.model)
    if args.method is None:
        args.method = method_of(type(model))
    curves = glance_curves(model, args.env, args.episodes)
    if not curves:
        raise SystemExit(f"{args.env} reports no classification metrics per glance.")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    steps = np.arange(len(next(iter(curves.values()))))
    columns = [steps, *list(curves.values())]
    np.savetxt(args.out.with_suffix(".csv"), np.stack(columns, axis=1), delimiter=",",
               header=",".join(["glance", *curves]), comments="", fmt="%.6g")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, len(curves), figsize=(5 * len(curves), 3.6))
    for axis, (metric, values) in zip(np.atleast_1d(axes), curves.items(), strict=False):
        axis.plot(steps, values, marker="o", label=f"{args.method} (ours)")
        paper = paper_curves.curve(args.env, args.method, PAPER_VEC_FILES[metric])  # MHSB-v0: HAMTactileClassification
        if paper is not None:
            axis.plot(paper["x"], paper["y_mean"], linestyle="--", label=f"{args.method} (paper, final policies)")
        axis.set_xlabel("glances")
        axis.set_ylabel(metric)
        axis.grid(alpha=0.3)
        axis.legend()
    # The paper's per-glance curves are of its fully trained policies; ours may be of any checkpoint, so say which.
    figure.suptitle(f"{args.env}: {args.method} after {model.num_timesteps:,} env steps, "
                    f"{args.episodes} evaluation episodes")
    figure.tight_layout()
    figure.savefig(args.out.with_suffix(".png"), dpi=120)
    print(f"wrote {args.out.with_suffix('.csv')} and {args.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
