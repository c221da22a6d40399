"""Register the apple_envs ids whenever gymnasium is imported, so ``gym.make("CircleSquare-v0")`` needs no import.

Gymnasium 1.x dropped its plugin entry points, so the package installs ``apple_envs.pth``, which imports this module at
interpreter start. It costs no more than adding one finder to ``sys.meta_path``: nothing of gymnasium, numpy or
apple_envs is imported until the program itself imports gymnasium. :func:`around_first_import` is also how
``apple_envs.registration`` hands the ids it shares with ap_gym over when ap_gym is imported.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import sys
import warnings
from collections.abc import Callable


class _AroundFirstImport(importlib.abc.MetaPathFinder):
    """Runs ``before`` and ``after`` around the first execution of the top-level module ``name``."""

    def __init__(self, name: str, before: Callable[[], None] | None, after: Callable[[], None] | None,
                 on_error: Callable[[], None] | None):
        self.name, self.before, self.after, self.on_error = name, before, after, on_error

    def find_spec(self, fullname, path, target=None):
        # Every lookup gets a wrapped spec until the module has actually been executed: a lookup that imports nothing
        # (``importlib.util.find_spec("gymnasium")``) must not use the hook up.
        if fullname != self.name:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.loader is None:
            return spec
        exec_module = spec.loader.exec_module
        finder = self

        def exec_around(module):
            if finder in sys.meta_path:
                sys.meta_path.remove(finder)
            if finder.before is not None:
                finder.before()
            try:
                exec_module(module)
            except BaseException:
                if finder.on_error is not None:
                    finder.on_error()
                raise
            if finder.after is not None:
                finder.after()

        spec.loader.exec_module = exec_around
        return spec


def around_first_import(
    name: str,
    before: Callable[[], None] | None = None,
    after: Callable[[], None] | None = None,
    on_error: Callable[[], None] | None = None,
) -> None:
    """Run ``before`` and ``after`` around the first import of module ``name`` (``on_error`` if it fails), unless it
    has been imported already or a hook for it is in place."""
    if name in sys.modules or any(isinstance(f, _AroundFirstImport) and f.name == name for f in sys.meta_path):
        return
    sys.meta_path.insert(0, _AroundFirstImport(name, before, after, on_error))


def _register_apple_envs() -> None:
    try:
        import apple_envs  # noqa: F401  (registers on import)
    except Exception as error:  # a broken install must not break every gymnasium user
        warnings.warn(f"apple_envs could not register its environments: {error!r}")


around_first_import("gymnasium", after=_register_apple_envs)
