"""Reading a model file's pickled fields without running code from it.

SB3 writes the fields of a model that JSON cannot hold (spaces, schedules, deques, numpy arrays, our presets) with
cloudpickle, and its ``load`` unpickles them; a crafted file can then run any code as it is opened. We read those fields
with an allowlist unpickler instead, the approach of ``torch.load(weights_only=True)``: a pickle may name only the
globals below (numpy's array and random-generator constructors, gymnasium's spaces, SB3's schedule and train-frequency
types, and this package's plain data classes), none of which runs code given to it. Anything else (a function, a
module attribute such as ``os.system``, a cloudpickled lambda) is refused with an error that names the field. The
decoded fields reach SB3's ``load`` as ``custom_objects``, so that SB3 unpickles nothing itself; the torch weights
SB3 reads with ``weights_only=True`` already.
"""

from __future__ import annotations

import base64
import io
import pickle
from pathlib import Path
from typing import Any

import torch

_NUMPY_CORE = {"_frombuffer", "_reconstruct", "scalar"}
_BIT_GENERATORS = {"MT19937", "PCG64", "PCG64DXSM", "Philox", "SFC64"}
_SPACES = {
    "box": "Box", "discrete": "Discrete", "dict": "Dict", "tuple": "Tuple", "multi_binary": "MultiBinary",
    "multi_discrete": "MultiDiscrete", "text": "Text", "sequence": "Sequence", "graph": "Graph", "oneof": "OneOf",
}

SAFE_GLOBALS: dict[str, set[str]] = {
    "builtins": {"set", "frozenset", "slice", "complex", "bytearray"},
    "collections": {"deque", "OrderedDict"},
    "numpy": {"dtype", "ndarray"},
    "numpy._core.numeric": _NUMPY_CORE,
    "numpy._core.multiarray": _NUMPY_CORE,
    "numpy.core.numeric": _NUMPY_CORE,  # files written with numpy 1.x
    "numpy.core.multiarray": _NUMPY_CORE,
    "numpy.random._pickle": {"__generator_ctor", "__bit_generator_ctor", "__randomstate_ctor"},
    "numpy.random.bit_generator": {"__pyx_unpickle_SeedSequence", "SeedSequence"},
    **{f"numpy.random._{name.lower()}": {name} for name in _BIT_GENERATORS},
    **{f"gymnasium.spaces.{module}": {name} for module, name in _SPACES.items()},
    "stable_baselines3.common.type_aliases": {"TrainFreq", "TrainFrequencyUnit"},
    "stable_baselines3.common.utils": {"FloatSchedule", "ConstantSchedule", "LinearSchedule"},
    "apple_envs.losses": {"CrossEntropyLoss", "MSELoss", "PoseLoss", "ZeroLoss", "WeightedLoss"},
    "sb3_apple.common.prediction": {"TargetLayout"},
    "sb3_apple.common.presets": {"ApplePreset"},
    "sb3_apple.common.schedules": {"UpdateAccumulator", "ExponentialSchedule"},
}


class UnsafeFieldError(ValueError):
    """A model file's pickled field names a global that :data:`SAFE_GLOBALS` does not allow."""


class _AllowlistUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if name in SAFE_GLOBALS.get(module, ()) or (module == "numpy.dtypes" and name.endswith("DType")):
            return super().find_class(module, name)
        if module == "torch" and isinstance(getattr(torch, name, None), torch.dtype):
            return getattr(torch, name)
        raise UnsafeFieldError(f"{module}.{name}")


def safe_loads(blob: bytes) -> Any:
    """``pickle.loads`` that constructs only the globals of :data:`SAFE_GLOBALS` (raises :class:`UnsafeFieldError`)."""
    return _AllowlistUnpickler(io.BytesIO(blob)).load()


def decode_pickled_fields(path: Path, data: dict[str, Any], skip: set[str]) -> dict[str, Any]:
    """The fields of a model file's ``data`` JSON that SB3 pickled, decoded by :func:`safe_loads`, except ``skip``.

    :raises ValueError: naming the file and the field when a field needs a global that is not allowed.
    """
    decoded = {}
    for key, item in data.items():
        if key in skip or not (isinstance(item, dict) and ":serialized:" in item):
            continue
        try:
            decoded[key] = safe_loads(base64.b64decode(item[":serialized:"]))
        except UnsafeFieldError as error:
            raise ValueError(
                f"{path}: the field {key!r} needs {error} to be unpickled, which could run code, so it is not loaded "
                "from a file that may come from someone else. Pass custom_objects={" + repr(key) + ": value} to "
                "replace the field, or trusted=True if you wrote the file yourself."
            ) from None
        except (pickle.UnpicklingError, EOFError, TypeError, ValueError, AttributeError, ImportError) as error:
            raise ValueError(f"{path}: the field {key!r} is damaged ({type(error).__name__}: {error}).") from error
    return decoded
