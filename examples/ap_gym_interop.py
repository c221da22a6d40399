"""Train AppleCrossQ on the public ap_gym CircleSquare, unchanged (needs `pip install -e .[apgym]`).

    python examples/ap_gym_interop.py --steps 20000
"""

import argparse

from sb3_apple import AppleCrossQ
from sb3_apple.common.evaluation import evaluate_active_perception
from sb3_apple.common.vec_env import make_active_perception_vec_env
from sb3_apple.cli.common import HelpFormatter


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--steps", type=int, default=20_000, help="env steps to train for")
    parser.add_argument("--eval-episodes", type=int, default=100, help="evaluation episodes")
    args = parser.parse_args()
    try:
        import ap_gym
    except ImportError as error:
        raise SystemExit(f"This example needs ap_gym ({error}); install it with: pip install -e .[apgym]") from None

    model = AppleCrossQ(ap_gym.make_vec("CircleSquare-v0", num_envs=4), learning_starts=min(5000, args.steps // 2))
    model.learn(args.steps, progress_bar=True)
    eval_env = make_active_perception_vec_env(ap_gym.make_vec("CircleSquare-v0", num_envs=16))
    results = evaluate_active_perception(model, eval_env, args.eval_episodes)
    print(f"ap_gym CircleSquare-v0 after {args.steps} steps: final accuracy {results['accuracy_final']:.3f}")


if __name__ == "__main__":
    main()
