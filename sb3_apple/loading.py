"""Open a saved model without knowing its class: :func:`load_model` reads it from the file."""

from __future__ import annotations

import os
from typing import Any

import sb3_apple
from sb3_apple.common.save_util import read_model_data


def saved_class_name(path: str | os.PathLike) -> str:
    """The name of the algorithm class that wrote the model file ``path`` (its current name, if it was renamed)."""
    path, _, name = read_model_data(path)
    if name is None:
        raise ValueError(
            f"{path} does not say which class wrote it (a file of another library, or of sb3-apple before 2026-12-16): "
            "load it with that class's load(), e.g. AppleCrossQ.load(path)."
        )
    return name


def load_model(path: str | os.PathLike, env: Any = None, **kwargs: Any) -> Any:
    """Load a model saved by any algorithm of sb3-apple, with the class that saved it.

    :param path: The ``.zip`` written by ``save()`` (the suffix may be left out).
    :param env: The env to continue training in, as for SB3's ``load``; None to only act and evaluate.
    :param kwargs: Further arguments of the class's ``load`` (``device``, ``trusted``, ``custom_objects``, ...).
    """
    name = saved_class_name(path)
    if name not in sb3_apple.__all__ or not name[0].isupper():
        raise ValueError(f"{path} was written by {name}, which is not an algorithm of sb3_apple; load it with that class.")
    return getattr(sb3_apple, name).load(path, env=env, **kwargs)
