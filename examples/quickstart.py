"""Train AppleCrossQ on CircleSquare, then print the evaluation accuracy it reached.

    python examples/quickstart.py                   # 75K env steps on the paper's 250K-step schedule
    python examples/quickstart.py --steps 250000    # the paper's full run

The schedules (UTD ratio, learning rates) run over the paper's 250K steps whatever --steps is, so a shorter run is
the first part of the paper's curve (at 75K steps the paper's CrossQ reaches a final accuracy of about 0.87).
"""

import argparse

from sb3_apple import AppleCrossQ
from sb3_apple.common.evaluation import evaluate_active_perception
from sb3_apple.common.vec_env import make_active_perception_vec_env
from sb3_apple.experiments.cli import HelpFormatter


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--steps", type=int, default=75_000, help="env steps to train for")
    parser.add_argument("--schedule-steps", type=int, default=250_000, help="horizon of the UTD/LR schedules")
    parser.add_argument("--eval-episodes", type=int, default=500, help="evaluation episodes on the test split")
    parser.add_argument("--seed", type=int, default=0, help="seed of the model and its envs")
    args = parser.parse_args()

    model = AppleCrossQ("CircleSquare-v0", schedule_horizon=args.schedule_steps, seed=args.seed)
    model.learn(args.steps, progress_bar=True)

    results = evaluate_active_perception(
        model, make_active_perception_vec_env("CircleSquare-v0", 16), args.eval_episodes
    )
    print(f"CircleSquare-v0 after {args.steps} steps: final accuracy {results['accuracy_final']:.3f}, "
          f"average accuracy {results['accuracy_avg']:.3f} ({args.eval_episodes} evaluation episodes)")


if __name__ == "__main__":
    main()
