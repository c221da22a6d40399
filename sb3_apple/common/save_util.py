"""Writing and reading model files: atomically, with the random generators' states, and without running code from them."""

from __future__ import annotations

import json
import os
import pickle
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from sb3_apple.common.safe_load import decode_pickled_fields

if TYPE_CHECKING:
    from sb3_apple.common.base import ActivePerceptionBase


def rng_states(device: torch.device) -> dict[str, Any]:
    """The states of the global random generators that training draws from (torch, numpy, CUDA on ``device``)."""
    states = {"torch": torch.get_rng_state().numpy(), "numpy": np.random.get_state()}
    if device.type == "cuda":
        states["cuda"] = torch.cuda.get_rng_state(device).numpy()
    return states


def restore_rng_states(states: dict[str, Any] | None, device: torch.device) -> None:
    """Set the generators to states from :func:`rng_states` (files without them leave the generators alone)."""
    if not states:
        return
    torch.set_rng_state(torch.from_numpy(states["torch"]))
    np.random.set_state(states["numpy"])
    if "cuda" in states and device.type == "cuda":
        torch.cuda.set_rng_state(torch.from_numpy(states["cuda"]), device)


# Algorithm classes that were renamed (CHANGELOG.md): a file saved under the old name loads with the new class.
RENAMED_CLASSES = {"AppleRND": "AppleRandomActions", "AppleRNDSAC": "AppleRandomActionsSAC"}


def current_class_name(name: str) -> str:
    """The current name of the class that a model file says wrote it."""
    return RENAMED_CLASSES.get(name, name)


def read_model_data(path: str | os.PathLike) -> tuple[Path, dict[str, Any], str | None]:
    """The model file at ``path`` (``.zip`` may be left out), its ``data`` JSON, and the current name of the class
    that saved it (None in files that do not say); a missing file raises ``FileNotFoundError``, anything that is not
    a model file one ``ValueError`` naming it."""
    path = Path(path)
    if path.suffix != ".zip" and not path.exists():
        path = path.with_name(path.name + ".zip")
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist; expected a model file written by save().")
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
    except (zipfile.BadZipFile, KeyError, ValueError, OSError) as error:
        raise ValueError(f"{path} is not a model file written by save() ({type(error).__name__}: {error}).") from error
    if not isinstance(data, dict):
        raise ValueError(f"{path} is not a model file written by save() (its data is not a mapping).")
    saved_by = data.get("_saved_by")
    return path, data, current_class_name(saved_by) if isinstance(saved_by, str) else None


def load_checked(
    cls: type[ActivePerceptionBase], load: Any, path: str | os.PathLike, trusted: bool = False, **kwargs: Any
) -> Any:
    """``load(path, **kwargs)`` after checking that ``path`` is a model file that ``cls`` wrote; every failure of a
    damaged or foreign file becomes one ``ValueError`` that names the file and what is wrong with it.

    Unless ``trusted``, no code from the file runs: its pickled fields are decoded by the allowlist unpickler of
    :mod:`sb3_apple.common.safe_load` and handed to ``load`` as ``custom_objects`` (the policy class is ``cls``'s own),
    so that SB3 unpickles nothing. ``trusted=True`` is SB3's own loading, for files you wrote yourself whose fields
    hold objects the allowlist refuses (a custom schedule function, say)."""
    path, data, saved_by = read_model_data(path)
    if saved_by is not None and saved_by != cls.__name__:
        raise ValueError(f"{path} holds an {saved_by} model: load it with {saved_by}.load, not {cls.__name__}.load.")
    if not trusted:
        replacements = {"policy_class": cls.apple_policy_class, **(kwargs.get("custom_objects") or {})}
        kwargs["custom_objects"] = {**decode_pickled_fields(path, data, skip=set(replacements)), **replacements}
    try:
        return load(path, **kwargs)
    except (KeyError, ValueError, RuntimeError, EOFError, AttributeError, TypeError, zipfile.BadZipFile,
            pickle.UnpicklingError) as error:
        raise ValueError(
            f"{path} could not be loaded as {cls.__name__} ({type(error).__name__}: {error}); the file is damaged or "
            "was written by an incompatible version."
        ) from error


def save_atomically(save: Any, path: str | os.PathLike, **kwargs: Any) -> None:
    """Call an SB3 ``save`` on a temporary file and move it into place, so that ``path`` is complete or untouched."""
    final = Path(path)
    if final.suffix != ".zip":
        final = final.with_name(final.name + ".zip")
    temporary = final.with_name(final.name + ".tmp")
    save(temporary, **kwargs)
    os.replace(temporary, final)
