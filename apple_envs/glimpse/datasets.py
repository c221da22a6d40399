"""Image sources of the glimpse tasks: CircleSquare, generated on the fly, and CIFAR-10, read from its binary files."""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from pathlib import Path

import numpy as np

DATA_DIR_ENV_VAR = "APPLE_DATA_DIR"


class ImageClassificationDataset(ABC):
    """A finite set of labelled images, addressed by index.

    Attributes ``num_classes`` and ``image_shape`` (height, width, channels) are set by subclasses.
    """

    num_classes: int
    image_shape: tuple[int, int, int]

    @abstractmethod
    def __len__(self) -> int:
        """Number of images."""

    @abstractmethod
    def get_batch(self, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Images as float32 in [0, 1] of shape ``(n, H, W, C)`` and their integer labels of shape ``(n,)``."""


class CircleSquareImages(ImageClassificationDataset):
    """Every CircleSquare image: a square (label 0) or a circle (label 1) centred on any pixel.

    The square covers the pixels within ``object_size / 2`` of its centre in both axes; the circle those within
    ``object_size / 2`` in Euclidean distance. Object pixels are 1; the background is the gradient
    ``1 - dist(pixel, centre) / ||(H, W)||`` (or 0 without gradient). Index ``i`` encodes
    ``label = i % 2`` and centre ``(row, col) = divmod(i // 2, W)``.

    :param image_size: Side length of the square image in pixels.
    :param object_size: Side length of the square and diameter of the circle in pixels.
    :param show_gradient: Whether the background carries the gradient towards the object.
    """

    def __init__(self, image_size: int = 28, object_size: int = 8, show_gradient: bool = True):
        self.num_classes = 2
        self.image_shape = (image_size, image_size, 1)
        self.object_size = object_size
        self.show_gradient = show_gradient
        rows, cols = np.meshgrid(np.arange(image_size), np.arange(image_size), indexing="ij")
        self._pixel_coords = np.stack([rows, cols], axis=-1).astype(np.float64)

    def __len__(self) -> int:
        return 2 * self.image_shape[0] * self.image_shape[1]

    def object_center(self, indices: np.ndarray) -> np.ndarray:
        """Pixel centre ``(row, col)`` of the object of each index, shape ``(n, 2)``."""
        rows, cols = np.divmod(np.asarray(indices) // 2, self.image_shape[1])
        return np.stack([rows, cols], axis=-1).astype(np.float64)

    def get_batch(self, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        indices = np.asarray(indices, dtype=np.int64)
        labels = indices % 2
        offset = self._pixel_coords[None] - self.object_center(indices)[:, None, None, :]
        distance = np.linalg.norm(offset, axis=-1)
        if self.show_gradient:
            images = 1.0 - distance / np.hypot(self.image_shape[0], self.image_shape[1])
        else:
            images = np.zeros_like(distance)
        radius = self.object_size / 2
        in_square = np.max(np.abs(offset), axis=-1) <= radius
        in_circle = distance <= radius
        is_object = np.where((labels == 0)[:, None, None], in_square, in_circle)
        images[is_object] = 1.0
        return images[..., None].astype(np.float32), labels


CIFAR10_TRAIN_FILES = tuple(f"data_batch_{i}.bin" for i in range(1, 6))
CIFAR10_TEST_FILES = ("test_batch.bin",)
_CIFAR10_RECORD_BYTES = 1 + 32 * 32 * 3


def read_cifar10_binary(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read one file of the official CIFAR-10 *binary* distribution.

    Each record is one label byte followed by 3072 pixel bytes: the red, green and blue planes of a 32x32 image, each
    row-major. Nothing is unpickled.

    :return: Images ``(n, 32, 32, 3)`` uint8 (channels-last) and labels ``(n,)`` int64.
    """
    raw = np.fromfile(path, dtype=np.uint8)
    if raw.size == 0 or raw.size % _CIFAR10_RECORD_BYTES != 0:
        raise ValueError(
            f"{path} is not a CIFAR-10 binary file: its size ({raw.size} bytes) is not a positive multiple of the "
            f"{_CIFAR10_RECORD_BYTES}-byte record (1 label byte + 3072 pixel bytes). Use the 'CIFAR-10 binary version' "
            f"(cifar-10-binary.tar.gz), not the Python or MATLAB version."
        )
    records = raw.reshape(-1, _CIFAR10_RECORD_BYTES)
    labels = records[:, 0].astype(np.int64)
    if labels.max() > 9:
        raise ValueError(f"{path} holds a label of {labels.max()}, but CIFAR-10 labels are 0..9; the file is corrupt.")
    images = records[:, 1:].reshape(-1, 3, 32, 32).transpose(0, 2, 3, 1)
    return np.ascontiguousarray(images), labels


def resolve_data_dir(data_dir: str | os.PathLike | None) -> Path | None:
    """The data directory given as an argument, else the one in ``$APPLE_DATA_DIR``, else None."""
    if data_dir is not None:
        return Path(data_dir).expanduser()
    from_env = os.environ.get(DATA_DIR_ENV_VAR)
    return Path(from_env).expanduser() if from_env else None


class CIFAR10Images(ImageClassificationDataset):
    """CIFAR-10 (10 classes, 32x32 RGB) from the official binary distribution.

    The files are looked up in ``data_dir`` or its subfolder ``cifar-10-batches-bin`` (the folder that the official
    tarball extracts to).

    :param data_dir: Directory with the binary files; defaults to ``$APPLE_DATA_DIR``.
    :param split: ``"train"`` (``data_batch_1.bin`` .. ``data_batch_5.bin``) or ``"test"`` (``test_batch.bin``).
    """

    def __init__(self, data_dir: str | os.PathLike | None = None, split: str = "train"):
        if split not in ("train", "test"):
            raise ValueError(f"split must be 'train' or 'test', got {split!r}.")
        file_names = CIFAR10_TRAIN_FILES if split == "train" else CIFAR10_TEST_FILES
        folder = self._find_folder(resolve_data_dir(data_dir), file_names)
        parts = [read_cifar10_binary(folder / name) for name in file_names]
        self._images = np.concatenate([images for images, _ in parts])
        self._labels = np.concatenate([labels for _, labels in parts])
        self.num_classes = 10
        self.image_shape = (32, 32, 3)

    @staticmethod
    def _find_folder(data_dir: Path | None, file_names: tuple[str, ...]) -> Path:
        how_to = (
            f"Download the CIFAR-10 binary version (https://www.cs.toronto.edu/~kriz/cifar-10-binary.tar.gz), extract "
            f"it, and pass its folder as data_dir=... or set {DATA_DIR_ENV_VAR}; the folder must hold "
            f"{', '.join(file_names)} (directly or in cifar-10-batches-bin/)."
        )
        if data_dir is None:
            raise FileNotFoundError(f"No CIFAR-10 data directory given. {how_to}")
        for folder in (data_dir, data_dir / "cifar-10-batches-bin"):
            if all((folder / name).is_file() for name in file_names):
                return folder
        missing = [name for name in file_names if not (data_dir / name).is_file()]
        raise FileNotFoundError(f"CIFAR-10 files {missing} are missing from {data_dir}. {how_to}")

    def __len__(self) -> int:
        return len(self._labels)

    def get_batch(self, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self._images[indices].astype(np.float32) / 255.0, self._labels[indices]
