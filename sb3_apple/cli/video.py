"""Record evaluation episodes of a trained agent as an MP4 and a GIF.

    sb3-apple video --model runs/crossq.zip --env CircleSquare-v0 --out docs/circle_square_crossq
    sb3-apple video --train-steps 5000 --env CircleSquare-v0 --out /tmp/quick   # trains briefly
    sb3-apple video --model runs/tactile_new/TactileMNIST-v0/runs/sac/seed_0/checkpoint-500004.zip \
        --env TactileMNIST-v0 --out docs/tactile_mnist_sac

Actions are sampled from the policy, as the evaluations behind our curves and the paper's are (``--deterministic``
takes the mean action). Each frame is the env's ``render_mode="rgb_array"`` picture: the image, the glimpse (or
sensor) and its trail coloured by the probability the prediction gave the true label (red 0, green 1), and the
current prediction.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import gymnasium as gym
import imageio.v2 as imageio

import apple_envs  # noqa: F401  (registers the ids)
from sb3_apple.cli.common import HelpFormatter
from sb3_apple.common.evaluation import evaluation_env_id
from sb3_apple.experiments.methods import METHODS
from sb3_apple.loading import load_model


def record_episodes(
    model, env_id: str, num_episodes: int, seed: int = 0, hold_frames: int = 2, deterministic: bool = False
) -> list[Any]:
    """Frames (``(H, W, 3)`` uint8 arrays) of ``num_episodes`` episodes; the last frame of each is held
    ``hold_frames`` times."""
    env = gym.make(env_id, render_mode="rgb_array")
    model.set_random_seed(seed)  # the sampled actions too, so that a video can be made again
    frames: list[Any] = []
    for episode in range(num_episodes):
        observation, _ = env.reset(seed=seed + episode)
        state, done = None, False
        frames.append(env.render())
        while not done:
            action, state = model.predict(observation, state, deterministic=deterministic)
            observation, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
            if not done:
                frames.append(env.render())
        frames.extend([frames[-1]] * hold_frames)
    env.close()
    return frames


def main(argv: list[str] | None = None, prog: str | None = None) -> None:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--model", type=Path, help="a saved model (.zip); without it, --train-steps trains one")
    parser.add_argument("--method", choices=sorted(METHODS), default="crossq",
                        help="the paper's method to train without --model (a saved model says its own class)")
    parser.add_argument("--env", default="CircleSquare-v0", help="env id")
    parser.add_argument("--train-steps", type=int, default=5000, help="env steps to train for without --model")
    parser.add_argument("--schedule-steps", type=int, default=None,
                        help="horizon of the UTD/LR schedules when training (default: --train-steps; the paper's run "
                             "length keeps a brief run at the schedule's start, e.g. 5000000 for TactileMNIST)")
    parser.add_argument("--episodes", type=int, default=4, help="episodes in the video")
    parser.add_argument("--fps", type=int, default=4, help="frames per second")
    parser.add_argument("--deterministic", action="store_true",
                        help="act with the mean action instead of sampling as the evaluations do")
    parser.add_argument("--out", type=Path, required=True, help="path without suffix: writes .mp4 and .gif")
    args = parser.parse_args(argv)

    if args.model is not None:
        model = load_model(args.model)
    else:
        model = METHODS[args.method].algorithm(args.env, learning_starts=min(5000, args.train_steps // 2),
                          schedule_horizon=args.schedule_steps or args.train_steps)
        model.learn(args.train_steps, progress_bar=True)
    # Episodes on held-out objects: the -test-v0 twin of the env when there is one.
    frames = record_episodes(model, evaluation_env_id(args.env), args.episodes, deterministic=args.deterministic)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(args.out.with_suffix(".gif"), frames, duration=1000 / args.fps, loop=0)
    imageio.mimsave(args.out.with_suffix(".mp4"), frames, fps=args.fps, macro_block_size=1)
    print(f"wrote {args.out.with_suffix('.gif')} and {args.out.with_suffix('.mp4')} ({len(frames)} frames)")


if __name__ == "__main__":
    main()
