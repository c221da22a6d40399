"""Evaluate the scripted CircleSquare agent against a random one (no learning involved).

The scripted agent climbs the background gradient and predicts by exact Bayesian inference over what it has seen;
the random agent wanders with the same predictor. The gap between them is what active perception is worth here.

    python examples/circle_square_scripted.py --episodes 2000
"""

import argparse

from apple_envs.glimpse import CircleSquareVectorEnv
from apple_envs.glimpse.scripted import CircleSquareScriptedAgent, evaluate_agent
from sb3_apple.cli.common import HelpFormatter


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--episodes", type=int, default=2000, help="evaluation episodes per policy")
    parser.add_argument("--n-envs", type=int, default=16, help="batched envs")
    parser.add_argument("--seed", type=int, default=0, help="seed of the evaluation episodes")
    args = parser.parse_args()

    results = {}
    for policy in ("gradient", "random"):
        agent = CircleSquareScriptedAgent(CircleSquareVectorEnv(args.n_envs), policy, seed=args.seed)
        results[policy] = evaluate_agent(agent, args.episodes, seed=args.seed, progress=True)
    print(f"\nCircleSquare-v0, {args.episodes} episodes per policy")
    print(f"{'policy':<10} {'final accuracy':>15} {'average accuracy':>17}")
    for policy, result in results.items():
        print(f"{policy:<10} {result['final_accuracy']:>15.3f} {result['average_accuracy']:>17.3f}")


if __name__ == "__main__":
    main()
