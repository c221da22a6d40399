"""Registration of every environment id with gymnasium, under its plain id and as ``apple_envs/<id>``.

Each id names a batched env class and its constructor arguments; ``gym.make`` returns its single-env view and
``gym.make_vec`` the batched implementation itself. Every id has a ``-sparse`` twin whose loss weight is 0 except at
the last step. The ``apple_envs/`` ids always resolve to ours. ap_gym registers seven of the same plain names (and
their twins) when it is imported: until then those plain ids are ours, and when ap_gym is imported they become its
(ours step aside first, so gymnasium has nothing to override and prints nothing), with one ``ApGymIdsWarning`` that
says so. Either way a plain id gives a working env, in any order of imports.
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import sys
import warnings
from typing import Any

import gymnasium as gym

from apple_envs.core import ActivePerceptionVectorEnv, SingleFromVectorEnv
from apple_envs.wrappers import SparseLabelVectorWrapper

NAMESPACE = "apple_envs"
_CIRCLE_SQUARE = "apple_envs.glimpse.circle_square:CircleSquareVectorEnv"
_CIFAR10 = "apple_envs.glimpse.glimpse_env:CIFAR10VectorEnv"
_TACTILE_MNIST = "apple_envs.tactile.tactile_mnist:TactileMNISTVectorEnv"
_TACTILE_VOLUME = "apple_envs.tactile.tactile_mnist:TactileMNISTVolumeVectorEnv"
_TOOLBOX = "apple_envs.tactile.toolbox:ToolboxVectorEnv"
_MHSB = "apple_envs.tactile.mhsb:MHSBVectorEnv"

# id -> (batched env class, constructor arguments)
ENVS: dict[str, tuple[str, dict[str, Any]]] = {
    "CircleSquare-v0": (_CIRCLE_SQUARE, {}),
    "CircleSquare-nograd-v0": (_CIRCLE_SQUARE, {"show_gradient": False}),
    "CircleSquareHideAndSeek-v0": (_CIRCLE_SQUARE, {"hide_and_seek": True, "step_limit": 32}),
    "CircleSquareHideAndSeekNoPrediction-v0": (
        _CIRCLE_SQUARE,
        {"hide_and_seek": True, "step_limit": 32, "with_prediction": False},
    ),
    "CIFAR10-v0": (_CIFAR10, {"split": "train"}),
    "CIFAR10-train-v0": (_CIFAR10, {"split": "train"}),
    "CIFAR10-test-v0": (_CIFAR10, {"split": "test"}),
    "TactileMNIST-v0": (_TACTILE_MNIST, {"split": "train"}),
    "TactileMNIST-train-v0": (_TACTILE_MNIST, {"split": "train"}),
    "TactileMNIST-test-v0": (_TACTILE_MNIST, {"split": "test"}),
    "TactileMNISTVolume-v0": (_TACTILE_VOLUME, {"split": "train"}),
    "TactileMNISTVolume-train-v0": (_TACTILE_VOLUME, {"split": "train"}),
    "TactileMNISTVolume-test-v0": (_TACTILE_VOLUME, {"split": "test"}),
    "Toolbox-v0": (_TOOLBOX, {}),
    "MHSB-v0": (_MHSB, {}),
    # The name of the same task in the authors' code and in the paper's data
    "HAMTactileClassification-v0": (_MHSB, {}),
}


# The plain ids (with their -sparse twins) that ap_gym 0.5-0.7 registers as well.
AP_GYM_IDS = frozenset({
    "CircleSquare-v0", "CircleSquare-nograd-v0", "CircleSquareHideAndSeek-v0", "CircleSquareHideAndSeekNoPrediction-v0",
    "CIFAR10-v0", "CIFAR10-train-v0", "CIFAR10-test-v0",
})


class ApGymIdsWarning(UserWarning):
    """ap_gym is imported, so the plain ids it shares with apple_envs are its; ours stay ``apple_envs/<id>``."""


def _load(class_path: str) -> type:
    module_name, class_name = class_path.split(":")
    return getattr(importlib.import_module(module_name), class_name)


def make_vector_env(
    vector_env_class: str,
    num_envs: int = 1,
    sparse_labels: bool = False,
    render_mode: str | None = None,
    **kwargs: Any,
) -> ActivePerceptionVectorEnv | SparseLabelVectorWrapper:
    """Build a registered batched env (the ``vector_entry_point`` of every id)."""
    env = _load(vector_env_class)(num_envs=num_envs, render_mode=render_mode, **kwargs)
    return SparseLabelVectorWrapper(env) if sparse_labels else env


def make_env(vector_env_class: str, sparse_labels: bool = False, render_mode: str | None = None, **kwargs: Any) -> gym.Env:
    """Build the single-env view of a registered env (the ``entry_point`` of every id)."""
    return SingleFromVectorEnv(make_vector_env(vector_env_class, 1, sparse_labels, render_mode, **kwargs))


def sparse_id(env_id: str) -> str:
    """``"CircleSquare-v0"`` -> ``"CircleSquare-sparse-v0"``."""
    name, version = env_id.rsplit("-v", 1)
    return f"{name}-sparse-v{version}"


def all_env_ids() -> list[str]:
    """Every plain id that this package registers, the sparse variants included."""
    return [variant for env_id in ENVS for variant in (env_id, sparse_id(env_id))]


def _register(env_id: str, vector_env_class: str, kwargs: dict[str, Any]) -> None:
    existing = gym.registry.get(env_id)
    if existing is not None:
        # Ours already (a second registration), or another package's: keep it either way.
        return
    gym.register(
        id=env_id,
        entry_point="apple_envs.registration:make_env",
        vector_entry_point="apple_envs.registration:make_vector_env",
        kwargs={"vector_env_class": vector_env_class, **kwargs},
    )


def register_envs() -> None:
    """Register every id (idempotent). The plain ids of :data:`AP_GYM_IDS` are ours until ap_gym is imported, and
    ap_gym's from then on (see the module's docstring)."""
    ap_gym_imported = "ap_gym" in sys.modules  # or being imported: its own import of gymnasium brought us here
    for env_id, (vector_env_class, kwargs) in ENVS.items():
        for variant, variant_kwargs in ((env_id, kwargs), (sparse_id(env_id), {**kwargs, "sparse_labels": True})):
            if not (ap_gym_imported and env_id in AP_GYM_IDS):
                _register(variant, vector_env_class, variant_kwargs)
            _register(f"{NAMESPACE}/{variant}", vector_env_class, variant_kwargs)
    if ap_gym_imported:
        _say_the_shared_ids_are_ap_gyms()
    elif importlib.util.find_spec("ap_gym") is not None:
        from _apple_envs_autoregister import around_first_import

        around_first_import("ap_gym", before=_unregister_shared_ids, after=_say_the_shared_ids_are_ap_gyms,
                            on_error=register_envs)


def _shared_ids() -> list[str]:
    return [variant for env_id in sorted(AP_GYM_IDS) for variant in (env_id, sparse_id(env_id))]


def _unregister_shared_ids() -> None:
    """Take our plain ids of :data:`AP_GYM_IDS` out of the registry, so that ap_gym registers its own over nothing."""
    for env_id in _shared_ids():
        spec = gym.registry.get(env_id)
        if spec is not None and spec.entry_point == "apple_envs.registration:make_env":
            del gym.registry[env_id]


@functools.cache  # once per process
def _say_the_shared_ids_are_ap_gyms() -> None:
    warnings.warn(
        f"ap_gym is imported, so the plain ids {', '.join(sorted(AP_GYM_IDS))} and their -sparse twins are ap_gym's; "
        "apple_envs' own are apple_envs/<id>, e.g. gym.make('apple_envs/CircleSquare-v0').",
        ApGymIdsWarning,
        stacklevel=2,
    )
