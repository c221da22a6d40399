"""The paper's published curves (``shared/reference/apple_paper_curves``), by our env and method names."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

# The paper's run length per env (its x axis ends there)
PAPER_STEPS = {
    "CircleSquare-v0": 250_000,
    "CircleSquareHideAndSeek-v0": 250_000,
    "CIFAR10-v0": 2_500_000,
    "TactileMNIST-v0": 5_000_000,
    "TactileMNISTVolume-v0": 5_000_000,
    "Toolbox-v0": 10_000_000,
    "HAMTactileClassification-v0": 1_000_000,
    "MHSB-v0": 1_000_000,
}
# Our ids whose paper data sits under another name
PAPER_NAMES = {"MHSB-v0": "HAMTactileClassification-v0"}
# Methods that the paper ran only in a longer experiment (CircleSquare, 10M steps), under that experiment's name
PAPER_METHODS = {"ppo": "ppo_long", "ppo_lstm": "ppo_ham_long", "rand_act_sac": "rand_act"}


def read_columns(path: Path) -> dict[str, np.ndarray]:
    """A CSV's columns as float arrays; an empty cell (a value not logged at that step) is NaN."""
    with path.open() as file:
        rows = list(csv.DictReader(file))
    return {key: np.array([float(row[key]) if row[key] else np.nan for row in rows]) for key in rows[0]} if rows else {}


class PaperCurves:
    """The paper's published curves in ``folder`` (``<env>/<method>/<curve>.csv`` with ``x, y_mean, y_std``), looked
    up by our env and method names (:data:`PAPER_NAMES`, :data:`PAPER_METHODS`).

    :param folder: The ``apple_paper_curves`` folder, or None when it is not at hand: every lookup is then None.
    """

    def __init__(self, folder: Path | None):
        if folder is not None and not folder.is_dir():
            raise FileNotFoundError(f"--paper-curves {folder} is not a folder of the paper's curves.")
        self.folder = folder

    def curve(self, env: str, method: str, name: str) -> dict[str, np.ndarray] | None:
        if self.folder is None:
            return None
        folder = self.folder / PAPER_NAMES.get(env, env)
        if not (folder / method).exists():
            method = PAPER_METHODS.get(method, method)
        path = folder / method / f"{name}.csv"
        return read_columns(path) if path.exists() else None


def default_paper_curves() -> Path | None:
    """``shared/reference/apple_paper_curves`` beside this checkout, where the project keeps it, if it is there."""
    folder = Path(__file__).resolve().parents[3] / "shared" / "reference" / "apple_paper_curves"
    return folder if folder.is_dir() else None
