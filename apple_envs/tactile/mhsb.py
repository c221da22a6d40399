"""MHSB: the haptic shape classification task of HAM (Fleer et al. 2020), on the four blocks of the Modular Haptic
Stimulus Board, sensed by a 16x16 Myrmex pressure array.

The original task is a table of pressure images, one per block and per point of a 41 x 41 grid of sensor positions
``x`` in [-1, 1] and angles ``phi`` in [-pi/2, pi/2], recorded in Gazebo; an action picks the nearest point. Here the
same table is generated from the block shapes with :class:`~apple_envs.tactile.sensor.PressureArray`, or read from
HAM's own ``objects.hdf5`` (needs ``h5py``: ``pip install sb3-apple[hdf5]``).

The generated table is a far easier task than the recorded one: every touch tells the four blocks apart, so every
method, HAM included, learns it many times sooner than the paper's curves show (docs/fidelity.md, row 21). Use
``data_file=`` to compare with the paper.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from apple_envs.core import ActivePerceptionVectorEnv
from apple_envs.losses import CrossEntropyLoss
from apple_envs.tactile.objects import HEIGHT_MAP_RESOLUTION
from apple_envs.tactile.sensor import PressureArray

GRID_SIZE = 41  # positions and angles per axis, as in HAM's data
BLOCK_NAMES = ("box", "rising_ramp", "convex_curve", "falling_ramp")
SENSOR_TRAVEL = 0.06  # x = +-1 puts the sensor's centre 6 cm either side of the block's centre
FEATURE_HALF_LENGTH = 0.03
FEATURE_HALF_WIDTH = 0.03
FEATURE_HEIGHT = 0.02
BOARD_HALF_SIZE = (0.12, 0.06)  # wide enough for the turned 8 cm array at either end of its travel


def block_height_map(name: str, resolution: float = HEIGHT_MAP_RESOLUTION) -> np.ndarray:
    """The height map (metres) of one block: a 6 x 6 cm feature, 2 cm high at most, in the middle of a flat board.

    ``box``: a flat-topped box. ``rising_ramp``: rises linearly along +x and drops at its end. ``convex_curve``: a
    half-cylinder across the board. ``falling_ramp``: the rising ramp mirrored.
    """
    xs = np.arange(-BOARD_HALF_SIZE[0], BOARD_HALF_SIZE[0] + resolution / 2, resolution)
    ys = np.arange(BOARD_HALF_SIZE[1], -BOARD_HALF_SIZE[1] - resolution / 2, -resolution)
    x, y = np.meshgrid(xs, ys)
    u = x / FEATURE_HALF_LENGTH  # [-1, 1] over the feature's length
    on_feature = (np.abs(u) <= 1.0) & (np.abs(y) <= FEATURE_HALF_WIDTH)
    profiles = {
        "box": np.ones_like(u),
        "rising_ramp": (u + 1.0) / 2.0,
        "convex_curve": np.sqrt(np.clip(1.0 - u**2, 0.0, 1.0)),
        "falling_ramp": (1.0 - u) / 2.0,
    }
    if name not in profiles:
        raise ValueError(f"Unknown block {name!r}; the MHSB blocks are {BLOCK_NAMES}.")
    return np.where(on_feature, FEATURE_HEIGHT * profiles[name], 0.0).astype(np.float32)


def generate_mhsb_table(sensor: PressureArray | None = None) -> np.ndarray:
    """Pressure images of every block at every grid point: ``(4, 41, 41, 16, 16)`` float32 in [0, 1]."""
    sensor = sensor or PressureArray()
    positions = np.linspace(-1.0, 1.0, GRID_SIZE) * SENSOR_TRAVEL
    angles = np.linspace(-np.pi / 2, np.pi / 2, GRID_SIZE)
    table = np.zeros((len(BLOCK_NAMES), GRID_SIZE, GRID_SIZE, *sensor.taxels), dtype=np.float32)
    origin = np.zeros(3)
    for k, name in enumerate(BLOCK_NAMES):
        heights = block_height_map(name)
        for i, position in enumerate(positions):
            for j, angle in enumerate(angles):
                table[k, i, j] = sensor.render(heights, HEIGHT_MAP_RESOLUTION, origin, np.array([position, 0.0, angle]))
    return table


@functools.cache
def _default_table() -> np.ndarray:
    table = generate_mhsb_table()
    table.flags.writeable = False  # shared by every env of the process
    return table


def load_ham_objects(path: str | os.PathLike) -> tuple[np.ndarray, list[str]]:
    """HAM's ``objects.hdf5``: one dataset per block of ``(positions, angles, 256)`` (or ``16, 16``) pressures.

    :return: The ``(classes, positions, angles, 16, 16)`` float32 table and the class names (sorted dataset names).
    """
    try:
        import h5py
    except ImportError:
        raise ImportError("Reading HAM's objects.hdf5 needs h5py: pip install sb3-apple[hdf5]") from None
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(
            f"{path} does not exist; expected HAM's objects.hdf5 (github.com/fleer/Haptic-Attention-Model)."
        )
    try:
        with h5py.File(path, "r") as file:
            names = sorted(file.keys())
            arrays = [np.asarray(file[name][()], dtype=np.float32) for name in names]
    except OSError as error:
        raise ValueError(f"{path} is not an HDF5 file ({error}); expected HAM's objects.hdf5.") from error
    expected = "one dataset per class of shape (positions, angles, 256) or (positions, angles, 16, 16)"
    if not arrays:
        raise ValueError(f"{path} holds no datasets; expected {expected}.")
    tables = []
    for name, array in zip(names, arrays, strict=False):
        if array.ndim < 3 or array.shape[:2] != arrays[0].shape[:2] or int(np.prod(array.shape[2:])) != 256:
            raise ValueError(f"{path}: dataset {name!r} has shape {array.shape}; expected {expected}, all alike.")
        tables.append(array.reshape(*array.shape[:2], 16, 16))
    return np.stack(tables), names


class MHSBVectorEnv(ActivePerceptionVectorEnv):
    """MHSB: tell which of four blocks is under a 16x16 pressure array from 10 touches at chosen places and angles.

    ## Action Space
    ``Dict(action=Box(-1, 1, (2,)), prediction=Box(-inf, inf, (4,)))``: the absolute touch ``(x, phi)``, ``x`` the
    sensor's position along the block and ``phi`` its angle scaled to [-pi/2, pi/2], each mapped to one of the 41 grid
    values (``snap``); and the logits of the four blocks.

    ## Observation Space
    ``Dict(sensor_img=Box(0, 1, (16, 16), float32), time_step=Box(-1, 1, ()))``: the pressure image of the last touch
    (zeros before the first) and ``2 t / T - 1``. As in HAM and the paper, the image is small enough to be flattened
    rather than fed to a vision encoder.

    ## Rewards
    Minus the cross-entropy of the logits normalized by ``ln 4`` (no action penalty: the touches are absolute).

    ## Starting State
    A uniformly random block; no touch yet.

    ## Episode End
    Terminates after 10 touches.

    :param num_envs: Number of batched sub-envs.
    :param data_file: HAM's ``objects.hdf5``; ``None`` generates the table from the block shapes (the default).
    :param step_limit: Touches per episode.
    :param snap: How an action picks its grid value: ``"floor"`` (the default) rounds ``(a + 1) / 2 * 40`` down, as
        the authors' env does; ``"nearest"`` takes the closest one, as the paper's text says (docs/fidelity.md, row 21).
    :param render_mode: ``None`` or ``"rgb_array"``.
    """

    metadata: dict[str, Any] = {**ActivePerceptionVectorEnv.metadata, "render_fps": 2}  # noqa: RUF012

    def __init__(
        self,
        num_envs: int,
        data_file: str | os.PathLike | None = None,
        step_limit: int = 10,
        snap: str = "floor",
        render_mode: str | None = None,
    ):
        if snap not in ("floor", "nearest"):
            raise ValueError(f"snap={snap!r}: use 'floor' (the authors' env) or 'nearest' (the paper's text).")
        self.snap = snap
        if data_file is None:
            self.table, self.class_names = _default_table(), list(BLOCK_NAMES)
        else:
            self.table, self.class_names = load_ham_objects(data_file)
        num_classes = len(self.class_names)
        image_shape = self.table.shape[-2:]
        super().__init__(
            num_envs,
            gym.spaces.Dict(
                {
                    "sensor_img": gym.spaces.Box(0.0, 1.0, image_shape, np.float32),
                    "time_step": gym.spaces.Box(-1.0, 1.0, (), np.float32),
                }
            ),
            gym.spaces.Box(-1.0, 1.0, (2,), np.float32),
            gym.spaces.Box(-np.inf, np.inf, (num_classes,), np.float32),
            gym.spaces.Discrete(num_classes),
            CrossEntropyLoss(num_classes),
            render_mode,
        )
        self.step_limit = step_limit
        self.labels = np.zeros(num_envs, dtype=np.int64)
        self.time_steps = np.zeros(num_envs, dtype=np.int64)
        self.images = np.zeros((num_envs, *image_shape), dtype=np.float32)
        self.grid_indices = np.zeros((num_envs, 2), dtype=np.int64)

    def _reset_envs(self, mask: np.ndarray) -> None:
        for i in np.flatnonzero(mask):
            self.labels[i] = self.env_rngs[i].integers(len(self.class_names))
        self.time_steps[mask] = 0
        self.images[mask] = 0.0

    def grid_index(self, inner_action: np.ndarray) -> np.ndarray:
        """Actions in [-1, 1]^2 -> the ``(position, angle)`` indices of the table (``snap``)."""
        sizes = np.array(self.table.shape[1:3])
        scaled = (np.clip(inner_action, -1.0, 1.0) + 1.0) / 2.0 * (sizes - 1)
        return (np.floor(scaled) if self.snap == "floor" else np.rint(scaled)).astype(np.int64)

    def _advance(
        self, inner_action: np.ndarray, prediction: Any, active: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        indices = self.grid_index(inner_action)
        env_ids = np.flatnonzero(active)
        self.grid_indices[env_ids] = indices[env_ids]
        self.images[env_ids] = self.table[self.labels[env_ids], indices[env_ids, 0], indices[env_ids, 1]]
        self.time_steps[env_ids] += 1
        terminated = active & (self.time_steps >= self.step_limit)
        return np.zeros(self.num_envs), terminated, np.zeros(self.num_envs, dtype=bool)

    def _observe(self) -> dict[str, np.ndarray]:
        return {
            "sensor_img": self.images.copy(),
            "time_step": (2.0 * self.time_steps / self.step_limit - 1.0).astype(np.float32),
        }

    def _prediction_target(self) -> np.ndarray:
        return self.labels.copy()

    def render(self) -> np.ndarray | None:  # type: ignore[override]  # one array for the batch, as ap_gym's
        """The last pressure image of each sub-env, enlarged to 128x128 grey RGB."""
        if self.render_mode != "rgb_array":
            return None
        scale = 128 // self.images.shape[1]
        frames = np.repeat(np.repeat((self.images * 255).astype(np.uint8), scale, axis=1), scale, axis=2)
        return np.repeat(frames[..., None], 3, axis=-1)
