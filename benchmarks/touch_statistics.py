"""What uniform random touches feel on a tactile task, beside the same reading of tactile-mnist's own episodes.

    python benchmarks/touch_statistics.py                      # TactileMNIST-test-v0, 96 episodes, the reference
    python benchmarks/touch_statistics.py --gif TactileMNIST-Depth-test-v0.gif --gif TactileMNIST-Depth-v0.gif

The reading, on the depth images (the indentation divided by the press depth: 1 where the gel is pressed fully, 0
where nothing touches it): a step *touches* the object when its image is not the flat plate (which, pressed 2.125 mm
like everything else, reads 1 everywhere); of a touching step, *contact* is the part of the pad that is pressed at
all (> 0.05) and *fully pressed* the part pressed to within 0.05 of the full depth. Each figure is a mean over
episodes, with its standard error over episodes.

The digits are read too: the larger and the smaller side of each episode's footprint on the plate (after its yaw),
and how far its centre lies from the plate's centre per axis. tactile-mnist's GIFs show the digit in a 3-D view of
the 12 cm plate, from the camera of their renderer (35 degrees above the plate, towards one corner): the plate's
four corners give the homography of the plate's plane, and the red digit's pixels, mapped onto it, its footprint
there, read on the frames of each episode in which the sensor hides least of it (at least 0.9 of the episode's
most red pixels; the median over those frames). A tube's top at height h then lands about (h, h) further from that
camera than its footprint, so our digits are read both ways: as they are, and as that view would show them (each
top point moved by (h, h)), which is the reading to set beside theirs.

``--gif`` reads an episode GIF of tactile-mnist's depth variants (``docs/img/env/TactileMNIST-Depth-*.gif`` in
TimSchneider42/tactile-mnist: 640 x 480 frames, 17 per episode, the depth image drawn with viridis in the top right
corner, yellow for no contact and dark violet for full): every pixel of the inset is decoded to the nearest viridis
colour, and the frames are read as above. ``REFERENCE`` holds what that reading gave on the two TactileMNIST depth
GIFs (20 episodes), and what was read off the same GIFs' 3-D view of the digits, so that the check runs offline.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import NamedTuple

import gymnasium as gym
import numpy as np

import apple_envs  # noqa: F401  (registers the ids in an editable install too)

CONTACT = 0.05  # indentation fraction above which a pixel counts as pressed
TACTILE_MNIST_INSET = (11, 153, 436, 626)  # rows and columns of the depth image in tactile-mnist's 640 x 480 frames
FRAMES_PER_EPISODE = 17  # 16 steps and the reset touch
# Outside the 3-D view of tactile-mnist's frames: the depth inset (top right) and the class-probability bars
# (bottom right), as (rows, columns) slices.
NOT_THE_VIEW = ((slice(0, 165), slice(425, None)), (slice(300, None), slice(430, None)))

# What this script's --gif reading gives on tactile-mnist's two TactileMNIST depth GIFs (test and train, 10 episodes
# each; read 2026-12-20), so that the comparison runs offline.
REFERENCE = {
    "touch rate": (0.424, 0.085),
    "contact | touch": (0.264, 0.028),
    "fully pressed | touch": (0.041, 0.005),
    "larger side, 3-D view (cm)": (6.037, 0.388),
    "smaller side, 3-D view (cm)": (4.431, 0.349),
    "centre offset per axis, 3-D view (cm)": (1.634, 0.138),
}


def mean_and_error(per_episode: list[float] | np.ndarray) -> tuple[float, float]:
    """Mean and standard error over episodes (0 for a single one)."""
    values = np.asarray(per_episode, dtype=np.float64)
    return float(values.mean()), float(values.std(ddof=1) / np.sqrt(len(values))) if len(values) > 1 else 0.0


class Reading(NamedTuple):
    touched: list[np.ndarray]  # per episode: one bool per step
    contact: list[np.ndarray]  # per episode: the pressed fraction of each touching step
    full: list[np.ndarray]

    @classmethod
    def of(cls, episodes: list[np.ndarray]) -> Reading:
        """Read episodes of depth images ``(steps, rows, cols)`` in [0, 1]."""
        reading = cls([], [], [])
        for images in episodes:
            flat = images.reshape(len(images), -1)
            touched = flat.min(axis=1) < 1.0 - CONTACT  # the flat plate reads 1 everywhere
            reading.touched.append(touched)
            reading.contact.append((flat[touched] > CONTACT).mean(axis=1))
            reading.full.append((flat[touched] > 1.0 - CONTACT).mean(axis=1))
        return reading

    def rows(self) -> dict[str, tuple[float, float]]:
        def pooled(parts: list[np.ndarray]) -> list[float]:
            return [float(part.mean()) for part in parts if len(part)]

        return {
            "touch rate": mean_and_error([float(t.mean()) for t in self.touched]),
            "contact | touch": mean_and_error(pooled(self.contact)),
            "fully pressed | touch": mean_and_error(pooled(self.full)),
        }


def viridis_to_depth(frames: np.ndarray) -> np.ndarray:
    """Indentation fractions from viridis-coloured RGB pixels (yellow 0, dark violet 1), by the nearest colour."""
    from matplotlib import colormaps

    palette = (colormaps["viridis"](np.linspace(0.0, 1.0, 256))[:, :3] * 255).astype(np.float32)
    pixels = frames.reshape(-1, 3).astype(np.float32)
    distances = (pixels**2).sum(1)[:, None] - 2 * pixels @ palette.T + (palette**2).sum(1)[None]
    return 1.0 - np.argmin(distances, axis=1).reshape(frames.shape[:-1]) / 255.0


def read_gif(path: Path, inset: tuple[int, int, int, int] = TACTILE_MNIST_INSET) -> tuple[list[np.ndarray], np.ndarray]:
    """The episodes of a tactile-mnist depth GIF as depth images, and :func:`read_gif_digits` of them."""
    import imageio.v3 as iio

    frames = iio.imread(path, index=None)
    if frames.ndim != 4 or len(frames) % FRAMES_PER_EPISODE:
        raise SystemExit(f"{path}: expected RGB frames, {FRAMES_PER_EPISODE} per episode; got {frames.shape}.")
    top, bottom, left, right = inset
    depth = viridis_to_depth(frames[:, top:bottom, left:right, :3])
    return list(depth.reshape(-1, FRAMES_PER_EPISODE, *depth.shape[1:])), read_gif_digits(frames[..., :3])


def digit_extent(points: np.ndarray) -> np.ndarray:
    """``(larger side, smaller side, |centre x|, |centre y|)`` of plate points ``(n, 2)``, in their units."""
    low, high = points.min(axis=0), points.max(axis=0)
    return np.array([(high - low).max(), (high - low).min(), *np.abs((low + high) / 2)])


def footprint(heights: np.ndarray, resolution: float, pose: np.ndarray, view_shift: bool) -> np.ndarray:
    """:func:`digit_extent` of an object on the plate, in cm; with ``view_shift`` as tactile-mnist's 3-D view shows
    it (every top point at height h also seen (h, h) further on)."""
    rows, cols = np.nonzero(heights > 0)
    h, w = heights.shape
    xy = np.stack([(cols - (w - 1) / 2) * resolution, ((h - 1) / 2 - rows) * resolution], axis=-1)
    cos, sin = np.cos(pose[2]), np.sin(pose[2])
    on_plate = xy @ np.array([[cos, sin], [-sin, cos]]) + pose[:2]
    if view_shift:
        on_plate = np.concatenate([on_plate, on_plate + heights[rows, cols][:, None]])
    return digit_extent(on_plate * 100)


def read_gif_digits(frames: np.ndarray, plate_size_cm: float = 12.0) -> np.ndarray:
    """:func:`digit_extent` (cm) of each episode's digit in the 3-D view of tactile-mnist's frames."""
    import cv2

    red, green, blue = (frames[..., k].astype(np.int32) for k in range(3))
    plate = (blue > red + 40) & (blue > green + 15)
    digit = (red > 110) & (green < 90) & (red > blue + 30)
    for rows, cols in NOT_THE_VIEW:
        plate[:, rows, cols] = digit[:, rows, cols] = False
    # The plate's corners in the image: its leftmost, lowest, rightmost and highest pixels over all frames.
    ys, xs = np.nonzero(plate.any(axis=0))
    corners = np.array([(xs[i], ys[i]) for i in (np.argmin(xs), np.argmax(ys), np.argmax(xs), np.argmin(ys))],
                       np.float32)
    half = plate_size_cm / 2
    homography = cv2.getPerspectiveTransform(corners, np.array([(-half, -half), (half, -half), (half, half),
                                                                (-half, half)], np.float32))
    readings = []
    for episode in digit.reshape(-1, FRAMES_PER_EPISODE, *digit.shape[1:]):
        counts = episode.sum(axis=(1, 2))
        per_frame = []
        for mask in episode[counts >= 0.9 * counts.max()]:
            ys, xs = np.nonzero(mask)
            points = cv2.perspectiveTransform(np.stack([xs, ys], -1)[None].astype(np.float32), homography)[0]
            # The 0.5% outermost pixels on each side are antialiasing and stray red, not the digit.
            low, high = np.percentile(points, 0.5, axis=0), np.percentile(points, 99.5, axis=0)
            per_frame.append(digit_extent(np.stack([low, high])))
        readings.append(np.median(per_frame, axis=0))
    return np.array(readings)


def digit_rows(extents: np.ndarray, label: str) -> dict[str, tuple[float, float]]:
    """Mean +- standard error over episodes of :func:`digit_extent` readings ``(episodes, 4)``."""
    return {
        f"larger side, {label} (cm)": mean_and_error(extents[:, 0]),
        f"smaller side, {label} (cm)": mean_and_error(extents[:, 1]),
        # Both axes of an episode count: the mean over episodes of their mean
        f"centre offset per axis, {label} (cm)": mean_and_error(extents[:, 2:].mean(axis=1)),
    }


def read_env(env_id: str, episodes: int, num_envs: int, seed: int, env_kwargs: dict) -> tuple[list[np.ndarray], dict]:
    """Uniform random episodes of one of our tactile envs with the depth sensor (the reset touch and every step's, as
    in tactile-mnist's GIFs), and the size and offset of each episode's digit."""
    env = gym.make_vec(env_id, num_envs=num_envs, sensor="depth", **env_kwargs)
    inner = env.unwrapped
    env.action_space.seed(seed)
    recorded: list[np.ndarray] = []
    as_is, as_viewed = [], []
    for round_index in range(-(-episodes // num_envs)):
        # Every sub-env's episode has the same length, so a reset of all of them starts each round.
        observation, _ = env.reset(seed=seed if round_index == 0 else None)
        for i in range(num_envs):
            heights, pose = inner.objects.heights(inner.object_indices[i]), inner.object_poses[i]
            as_is.append(footprint(heights, inner.objects.resolution, pose, view_shift=False))
            as_viewed.append(footprint(heights, inner.objects.resolution, pose, view_shift=True))
        frames = [observation["sensor_img"][..., 0]]
        done = np.zeros(num_envs, dtype=bool)
        while not done.all():
            observation, _, terminated, truncated, _ = env.step(env.action_space.sample())
            frames.append(observation["sensor_img"][..., 0])
            done |= terminated | truncated
        recorded.extend(np.stack(frames, axis=1))
    env.close()
    digits = {**digit_rows(np.array(as_is[:episodes]), "on the plate"),
              **digit_rows(np.array(as_viewed[:episodes]), "3-D view")}
    return recorded[:episodes], digits


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="apple_envs/TactileMNIST-test-v0", help="our tactile env id")
    parser.add_argument("--episodes", type=int, default=96, help="random episodes of our env")
    parser.add_argument("--n-envs", type=int, default=16)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY=VALUE",
                        help="env arguments, e.g. digits=sklearn")
    parser.add_argument("--gif", type=Path, action="append", default=[],
                        help="a tactile-mnist depth GIF to read the same way (repeatable: episodes are pooled)")
    args = parser.parse_args()
    env_kwargs = dict(item.split("=", 1) for item in args.env_kwargs)

    episodes, digits = read_env(args.env, args.episodes, args.n_envs, args.seed, env_kwargs)
    columns = {f"ours ({args.env}, {len(episodes)} episodes)": {**Reading.of(episodes).rows(), **digits}}
    if args.gif:
        gifs = [read_gif(path) for path in args.gif]
        gif_episodes = [episode for episodes, _ in gifs for episode in episodes]
        gif_digits = np.concatenate([digits for _, digits in gifs])
        columns[f"GIFs ({len(gif_episodes)} episodes)"] = {**Reading.of(gif_episodes).rows(),
                                                           **digit_rows(gif_digits, "3-D view")}
    columns["tactile-mnist (REFERENCE)"] = REFERENCE
    print("mean +- standard error over episodes")
    names = list(dict.fromkeys(name for column in columns.values() for name in column))
    print(f"{'':<40}" + "".join(f"{title:>40}" for title in columns))
    for name in names:
        cells = []
        for column in columns.values():
            value = column.get(name)
            if value is None:
                cells.append("-")
            elif value[1] is None:
                cells.append(f"{value[0]:.3f}")
            else:
                cells.append(f"{value[0]:.3f} +- {value[1]:.3f}")
        print(f"{name:<40}" + "".join(f"{cell:>40}" for cell in cells))


if __name__ == "__main__":
    main()
