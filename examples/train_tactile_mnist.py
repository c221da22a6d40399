"""Train AppleSAC or AppleCrossQ on TactileMNIST with evaluation on held-out digits, TensorBoard and checkpoints.

    python examples/train_tactile_mnist.py --method crossq --steps 5000000 --out runs/tactile_mnist
    tensorboard --logdir runs/tactile_mnist/tb

Run the same command again after an interruption and it resumes from the last checkpoint (model, optimizer, replay
buffer and schedules), evaluating and checkpointing as before. The paper trains 5M steps; on a CPU expect a few env
steps per second with the ViT, so use a GPU for full runs.
"""

import argparse
from pathlib import Path

from sb3_apple.common.callbacks import AppleEvalCallback, AtomicCheckpointCallback, load_checkpoint
from sb3_apple.common.evaluation import evaluate_active_perception
from sb3_apple.common.vec_env import make_active_perception_vec_env
from sb3_apple.cli.common import HelpFormatter
from sb3_apple.experiments.methods import METHODS

ENV_ID = "TactileMNIST-v0"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--method", choices=["crossq", "sac"], default="crossq", help="APPLE-CrossQ or APPLE-SAC")
    parser.add_argument("--steps", type=int, default=5_000_000, help="env steps in total (a resumed run counts on)")
    parser.add_argument("--out", type=Path, default=Path("runs/tactile_mnist"), help="run folder (re-running resumes it)")
    parser.add_argument("--eval-every", type=int, default=50_000, help="env steps between evaluations")
    parser.add_argument("--eval-episodes", type=int, default=200, help="episodes per evaluation")
    parser.add_argument("--checkpoint-every", type=int, default=50_000, help="env steps between checkpoints")
    parser.add_argument("--learning-starts", type=int, default=5000, help="random steps before updates")
    parser.add_argument("--buffer-size", type=int, default=None, help="transitions (default: the preset's 3M)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the model, its envs and its evaluations")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch CPU threads (default 1: more gain little on small boxes and lose much when shared)")
    parser.add_argument("--max-objects", type=int, default=None,
                        help="digits per split (default: all 4,000 and 1,000; fewer start faster, for a trial)")
    args = parser.parse_args()

    env_kwargs = {} if args.max_objects is None else {"max_objects": args.max_objects}
    algorithm = METHODS[args.method].algorithm
    checkpoint = args.out / "checkpoint"
    model = load_checkpoint(algorithm, checkpoint, tensorboard_log=str(args.out / "tb"))
    if model is not None:
        model.set_env(make_active_perception_vec_env(ENV_ID, model.n_envs, env_kwargs))
        print(f"resuming {checkpoint}.json at {model.num_timesteps} steps")
    else:
        extra = {} if args.buffer_size is None else {"buffer_size": args.buffer_size}
        model = algorithm(
            ENV_ID,
            env_kwargs=env_kwargs,
            schedule_horizon=args.steps,  # the UTD and learning-rate schedules span the whole run
            learning_starts=args.learning_starts,
            tensorboard_log=str(args.out / "tb"),
            seed=args.seed,
            **extra,
        )
    model.torch_threads = args.threads  # learn() applies it
    callbacks = [
        # Evaluates on TactileMNIST-test-v0: digits the agent never trains on.
        AppleEvalCallback(ENV_ID, args.eval_every, args.eval_episodes, env_kwargs=env_kwargs, log_path=args.out / "eval.csv"),
        AtomicCheckpointCallback(args.checkpoint_every, checkpoint, save_replay_buffer=True),
    ]
    remaining = args.steps - model.num_timesteps
    if remaining > 0:
        model.learn(remaining, callback=callbacks, reset_num_timesteps=model.num_timesteps == 0,
                    tb_log_name=args.method, progress_bar=True)  # the callback checkpoints the final state

    results = evaluate_active_perception(model, make_active_perception_vec_env("TactileMNIST-test-v0", 8, env_kwargs),
                                          args.eval_episodes)
    print(f"TactileMNIST-test-v0 after {model.num_timesteps} steps: final accuracy {results['accuracy_final']:.3f}, "
          f"average accuracy {results['accuracy_avg']:.3f}")


if __name__ == "__main__":
    main()
