"""Draw episodes of the tactile tasks: the plate seen from above with the sensor's trail, beside the tactile image.

    python examples/tactile_episode.py --out docs/tactile_envs.png

The sensor follows a fixed raster (right, up, left, up, ...), and the prediction stays uniform, so the trail is
coloured by an undecided guess; ``sb3-apple video`` draws a trained agent instead.
"""

import argparse
from pathlib import Path

import cv2
import gymnasium as gym
import numpy as np

import apple_envs  # noqa: F401  (registers the ids)
from sb3_apple.cli.common import HelpFormatter

ENV_IDS = ["TactileMNIST-v0", "TactileMNISTVolume-v0", "Toolbox-v0"]


def raster_action(t: int, leg: int = 4) -> np.ndarray:
    """Move ``leg`` steps along x, one step up, ``leg`` steps back, one up, and so on (z, the third component, 0)."""
    period = 2 * (leg + 1)
    phase = t % period
    if phase == leg or phase == period - 1:
        return np.array([0.0, 1.0, 0.0], np.float32)
    return np.array([1.0 if phase < leg else -1.0, 0.0, 0.0], np.float32)


def episode_frames(env_id: str, seed: int, snapshots: list[int], max_objects: int | None = None) -> list[np.ndarray]:
    kwargs = {} if max_objects is None or env_id.startswith("Toolbox") else {"max_objects": max_objects}
    env = gym.make(env_id, render_mode="rgb_array", **kwargs)
    env.reset(seed=seed)
    prediction = np.zeros(env.action_space["prediction"].shape, np.float32)
    frames = []
    for t in range(max(snapshots)):
        env.step({"action": raster_action(t), "prediction": prediction})
        if t + 1 in snapshots:
            frames.append(env.render())
    return frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("tactile_envs.png"), help="image to write")
    parser.add_argument("--seed", type=int, default=0, help="seed of the episodes")
    parser.add_argument("--max-objects", type=int, default=None,
                        help="digits to build per task (default: all; fewer start faster, another digit may be drawn)")
    args = parser.parse_args()
    rows = []
    for env_id in ENV_IDS:
        frames = episode_frames(env_id, args.seed, snapshots=[4, 8, 16], max_objects=args.max_objects)
        row = np.concatenate(frames, axis=1)
        cv2.putText(row, env_id, (4, row.shape[0] - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
        rows.append(row)
    picture = np.concatenate(rows, axis=0)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
    print(f"wrote {args.out} ({picture.shape[1]}x{picture.shape[0]})")


if __name__ == "__main__":
    main()
