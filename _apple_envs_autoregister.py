"""Register the apple_envs ids whenever gymnasium is imported, so ``gym.make("CircleSquare-v0")`` needs no import.

Gymnasium 1.x dropped its plugin entry points, so the package installs ``apple_envs.pth``, which imports this module at
interpreter start. It costs no more than adding one finder to ``sys.meta_path``: nothing of gymnasium, numpy or
apple_envs is imported until the program itself imports gymnasium.
"""

import importlib.abc
import importlib.machinery
import sys
import warnings


class _RegisterAfterGymnasium(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path, target=None):
        # Every lookup gets a wrapped spec until gymnasium has actually been executed: a lookup that imports nothing
        # (``importlib.util.find_spec("gymnasium")``) must not use the hook up.
        if fullname != "gymnasium":
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.loader is None:
            return spec
        exec_gymnasium = spec.loader.exec_module
        finder = self

        def exec_and_register(module):
            exec_gymnasium(module)
            if finder in sys.meta_path:
                sys.meta_path.remove(finder)
            try:
                import apple_envs  # noqa: F401  (registers on import)
            except Exception as error:  # a broken install must not break every gymnasium user
                warnings.warn(f"apple_envs could not register its environments: {error!r}")

        spec.loader.exec_module = exec_and_register
        return spec


if "gymnasium" not in sys.modules and not any(isinstance(f, _RegisterAfterGymnasium) for f in sys.meta_path):
    sys.meta_path.insert(0, _RegisterAfterGymnasium())
