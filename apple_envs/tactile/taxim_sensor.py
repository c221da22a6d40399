"""The GelSight Mini rendered by Taxim (the ``taxim`` package, ``pip install "taxim[jax-cpu]"``), as tactile-mnist does.

Taxim's calibrated shading, background and shadows, on the same height-map crops as :class:`GelSightMini`. It costs
about 30 ms per 32x32 touch on a CPU (against tens of microseconds for the analytic model), so use it to check a policy
against Taxim's appearance rather than to train from scratch on a CPU.
"""

from __future__ import annotations

import numpy as np

from apple_envs.tactile.sensor import GelSightMini, press

# tactile-mnist renders with this contact scale
TAXIM_PARAMS = {"simulator": {"contact_scale": 0.6}}


class TaximGelSight(GelSightMini):
    """A GelSight Mini whose images Taxim renders from the indentation (uint8 RGB).

    :param image_size: ``(rows, cols)`` of the output image.
    """

    def __init__(self, image_size: tuple[int, int] = (32, 32)):
        super().__init__(image_size, output="rgb", supersample=1)
        try:
            import jax
            from taxim import CALIB_GELSIGHT_MINI
            from taxim.taxim_jax import TaximJax
        except ImportError:
            raise ImportError('sensor="taxim" needs the taxim package: pip install "taxim[jax-cpu]"') from None
        self.taxim = TaximJax(calib_folder=CALIB_GELSIGHT_MINI, device=jax.devices("cpu")[0], params=TAXIM_PARAMS)
        self._empty = self._to_uint8(self.taxim.render(np.full(self.image_size, -self.indentation * 1000, np.float32)))

    def render(self, patch: np.ndarray) -> tuple[np.ndarray, float]:
        _, surface = press(patch, self.indentation)
        # Taxim's height map: millimetres from the gel's surface towards the object, negative where it presses in.
        height_map_mm = ((surface - patch) * 1000).astype(np.float32)
        return self._to_uint8(self.taxim.render(height_map_mm)), surface

    @staticmethod
    def _to_uint8(image: np.ndarray) -> np.ndarray:
        return np.clip(np.rint(np.asarray(image) * 255), 0, 255).astype(np.uint8)

    @property
    def empty_image(self) -> np.ndarray:
        return self._empty
