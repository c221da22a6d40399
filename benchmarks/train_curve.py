"""Train one APPLE run with periodic evaluation and atomic checkpoints; restarting the command resumes it.

    python benchmarks/train_curve.py --algo crossq --env CircleSquare-v0 --steps 100000 --schedule-steps 250000 \
        --seed 0 --out runs/circle_square_crossq_s0

Writes ``<out>/eval.csv`` (one row per evaluation), ``<out>/checkpoint.zip`` and its replay buffer, and TensorBoard
logs under ``<out>/tb``.
"""

import argparse
from pathlib import Path

import torch

from sb3_apple import AppleCrossQ, AppleSAC
from sb3_apple.common.callbacks import AppleEvalCallback, AtomicCheckpointCallback
from sb3_apple.common.vec_env import make_active_perception_vec_env

ALGORITHMS = {"crossq": AppleCrossQ, "sac": AppleSAC}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=sorted(ALGORITHMS), default="crossq")
    parser.add_argument("--env", default="CircleSquare-v0")
    parser.add_argument("--steps", type=int, required=True, help="env steps to train for (in total)")
    parser.add_argument("--schedule-steps", type=int, default=None, help="horizon of the UTD/LR schedules")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--eval-every", type=int, default=5000)
    parser.add_argument("--eval-episodes", type=int, default=200)
    parser.add_argument("--checkpoint-every", type=int, default=5000)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the updates are too small to gain)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    algorithm = ALGORITHMS[args.algo]
    checkpoint = args.out / "checkpoint"
    if checkpoint.with_suffix(".zip").exists():
        model = algorithm.load(checkpoint)
        model.set_env(make_active_perception_vec_env(args.env, model.n_envs))
        model.load_replay_buffer(checkpoint.with_name("checkpoint_replay_buffer.pkl"))
        print(f"resuming at {model.num_timesteps} env steps")
        reset = False
    else:
        model = algorithm(
            args.env, schedule_horizon=args.schedule_steps or args.steps, seed=args.seed,
            tensorboard_log=str(args.out / "tb"),
        )
        reset = True
    remaining = args.steps - model.num_timesteps
    callbacks = [
        AppleEvalCallback(args.env, args.eval_every, args.eval_episodes, log_path=args.out / "eval.csv", verbose=1),
        AtomicCheckpointCallback(args.checkpoint_every, checkpoint, save_replay_buffer=True),
    ]
    if remaining > 0:
        model.learn(remaining, callback=callbacks, reset_num_timesteps=reset, tb_log_name=args.algo)


if __name__ == "__main__":
    main()
