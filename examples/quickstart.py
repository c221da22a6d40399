"""Train AppleCrossQ on CircleSquare, then print the evaluation accuracy it reached.

    python examples/quickstart.py                   # 75K env steps on the paper's 250K-step schedule
    python examples/quickstart.py --steps 250000    # the paper's full run

The schedules (UTD ratio, learning rates) run over the paper's 250K steps whatever --steps is, so a shorter run is
the first part of the paper's curve (at 75K steps the paper's CrossQ reaches a final accuracy of about 0.87).

Nothing is lost when the run stops: a checkpoint is written every --checkpoint-every steps into --out, and the same
command resumes from it. At the end the model is saved as ``<out>/model.zip``; open it with
``sb3_apple.load_model``.
"""

import argparse
from pathlib import Path

from sb3_apple import AppleCrossQ
from sb3_apple.cli.common import HelpFormatter
from sb3_apple.common.callbacks import AtomicCheckpointCallback, load_checkpoint
from sb3_apple.common.evaluation import evaluate_active_perception
from sb3_apple.common.vec_env import make_active_perception_vec_env

ENV = "CircleSquare-v0"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--steps", type=int, default=75_000, help="env steps to train for")
    parser.add_argument("--schedule-steps", type=int, default=250_000, help="horizon of the UTD/LR schedules")
    parser.add_argument("--eval-episodes", type=int, default=200,
                        help="evaluation episodes (fresh random images; CircleSquare has no held-out split)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the model and its envs")
    parser.add_argument("--out", type=Path, default=Path("runs/quickstart"),
                        help="folder of the checkpoints and the final model (re-running the command resumes there)")
    parser.add_argument("--checkpoint-every", type=int, default=5000, help="env steps between checkpoints")
    args = parser.parse_args()

    checkpoint = args.out / "checkpoint"
    model = load_checkpoint(AppleCrossQ, checkpoint, env=make_active_perception_vec_env(ENV, 4))
    if model is None:
        model = AppleCrossQ(ENV, schedule_horizon=args.schedule_steps, seed=args.seed)
    else:
        print(f"Resuming {checkpoint}.json from env step {model.num_timesteps:,}.")
    remaining = args.steps - model.num_timesteps
    if remaining > 0:
        model.learn(remaining, callback=AtomicCheckpointCallback(args.checkpoint_every, checkpoint, save_replay_buffer=True),
                    reset_num_timesteps=model.num_timesteps == 0, progress_bar=True)
    model.save(args.out / "model.zip")
    print(f"Saved the model after {model.num_timesteps:,} env steps to {args.out / 'model.zip'} "
          f"(checkpoints: {checkpoint}.json).")

    results = evaluate_active_perception(model, make_active_perception_vec_env(ENV, 16), args.eval_episodes)
    print(f"{ENV} after {model.num_timesteps} steps: final accuracy {results['accuracy_final']:.3f}, "
          f"average accuracy {results['accuracy_avg']:.3f} ({args.eval_episodes} evaluation episodes)")


if __name__ == "__main__":
    main()
