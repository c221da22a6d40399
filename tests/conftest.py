import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch

from apple_envs.glimpse.datasets import CIFAR10_TEST_FILES, CIFAR10_TRAIN_FILES

CIFAR_RECORDS_PER_FILE = 4

# The networks of the tests are tiny: one thread avoids oversubscribing CI's two cores.
torch.set_num_threads(1)

# The tactile objects are built once per test session into a fresh cache, never into the user's own, and removed
# when the session ends. pytest-xdist's workers inherit the cache of the process that started them (writes to it are
# atomic), so a set that one worker built is there for the other; that process removes it.
if "PYTEST_XDIST_WORKER" not in os.environ:
    os.environ["APPLE_ENVS_CACHE"] = tempfile.mkdtemp(prefix="apple_envs_cache_")


def pytest_unconfigure(config: pytest.Config) -> None:
    if "PYTEST_XDIST_WORKER" not in os.environ:
        shutil.rmtree(os.environ["APPLE_ENVS_CACHE"], ignore_errors=True)


def _write_cifar10_binary(path: Path, images: np.ndarray, labels: np.ndarray) -> None:
    """Write images (n, 32, 32, 3) uint8 in the official layout: a label byte, then the R, G and B planes."""
    planes = images.transpose(0, 3, 1, 2).reshape(len(images), -1)
    records = np.concatenate([labels.astype(np.uint8)[:, None], planes], axis=1)
    path.write_bytes(records.astype(np.uint8).tobytes())


@pytest.fixture
def write_cifar10_binary():
    """The writer of CIFAR-10's binary layout (a label byte, then the R, G and B planes), for files a test makes."""
    return _write_cifar10_binary


@pytest.fixture
def restore_gym_registry():
    """Puts gymnasium's registry back as it was when the test ends (importing ap_gym registers ids of its own)."""
    import gymnasium as gym

    saved = dict(gym.registry)
    yield
    gym.registry.clear()
    gym.registry.update(saved)


@pytest.fixture
def cifar_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A tiny CIFAR-10 binary distribution in cifar-10-batches-bin/ (4 images per file), announced through
    APPLE_DATA_DIR."""
    folder = tmp_path / "cifar-10-batches-bin"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for name in CIFAR10_TRAIN_FILES + CIFAR10_TEST_FILES:
        images = rng.integers(0, 256, size=(CIFAR_RECORDS_PER_FILE, 32, 32, 3), dtype=np.uint8)
        _write_cifar10_binary(folder / name, images, rng.integers(0, 10, size=CIFAR_RECORDS_PER_FILE))
    monkeypatch.setenv("APPLE_DATA_DIR", str(tmp_path))
    return folder
