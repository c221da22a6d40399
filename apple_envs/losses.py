"""Prediction losses of the active-perception protocol.

Every loss has a numpy path (used by the environments to compute rewards) and a torch path (used by the algorithms,
which recompute rewards with the current prediction head at sampling time). Both work over arbitrary leading batch
shapes and agree to float precision. Losses are normalized so that a blind guess costs 1: this keeps the scale of the
loss term in the reward comparable across tasks.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import torch


def log_softmax_numpy(logits: np.ndarray) -> np.ndarray:
    """Numerically stable log-softmax over the last axis, in float64."""
    logits = np.asarray(logits, dtype=np.float64)
    shifted = logits - np.max(logits, axis=-1, keepdims=True)
    return shifted - np.log(np.sum(np.exp(shifted), axis=-1, keepdims=True))


def softmax_numpy(logits: np.ndarray) -> np.ndarray:
    """Softmax over the last axis, in float64 (the probabilities of :func:`log_softmax_numpy`)."""
    return np.exp(log_softmax_numpy(logits))


class LossFn(ABC):
    """A prediction loss ``loss(prediction, target)`` with a numpy and a torch implementation.

    The argument ``batch_shape`` gives the leading batch dimensions; it is needed by losses that cannot infer it from
    the prediction (the zero loss of tasks without a prediction).
    """

    @abstractmethod
    def numpy(self, prediction: Any, target: Any, batch_shape: tuple[int, ...] = ()) -> np.ndarray:
        """The loss as an array of shape ``batch_shape``."""

    @abstractmethod
    def torch(self, prediction: Any, target: Any, batch_shape: tuple[int, ...] = ()) -> torch.Tensor:
        """The differentiable loss as a tensor of shape ``batch_shape``."""

    def numpy_loss_and_metrics(
        self, prediction: Any, target: Any, batch_shape: tuple[int, ...] = ()
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The loss and the per-sample metrics that the environments report in ``info["prediction"]["metrics"]``."""
        return self.numpy(prediction, target, batch_shape), {}

    def __call__(self, prediction: Any, target: Any, batch_shape: tuple[int, ...] = ()) -> np.ndarray:
        return self.numpy(prediction, target, batch_shape)


class CrossEntropyLoss(LossFn):
    """Cross-entropy of class logits against an integer label, by default divided by ``ln K`` so that a uniform
    prediction costs 1 (ap_gym 0.5.0's normalized loss); ``normalize=False`` gives the plain cross-entropy that
    tactile-mnist's envs use.

    Metrics: ``accuracy`` (1 when the probability of the true class exceeds ``1/K``, as the paper counts a step as
    correct) and ``correct_label_prob`` (the probability of the true class).

    :param num_classes: Number of classes ``K`` (at least 2).
    :param normalize: Divide by ``ln K``.
    """

    def __init__(self, num_classes: int, normalize: bool = True):
        if num_classes < 2:
            raise ValueError(f"CrossEntropyLoss needs at least 2 classes, got num_classes={num_classes}.")
        self.num_classes = num_classes
        self.scale = 1.0 / math.log(num_classes) if normalize else 1.0

    def _true_class_log_prob_numpy(self, prediction: np.ndarray, target: np.ndarray) -> np.ndarray:
        log_probs = log_softmax_numpy(prediction)
        target = np.asarray(target, dtype=np.int64)
        return np.take_along_axis(log_probs, target[..., None], axis=-1)[..., 0]

    def numpy(self, prediction: np.ndarray, target: np.ndarray, batch_shape: tuple[int, ...] = ()) -> np.ndarray:
        return -self._true_class_log_prob_numpy(prediction, target) * self.scale

    def torch(self, prediction: torch.Tensor, target: torch.Tensor, batch_shape: tuple[int, ...] = ()) -> torch.Tensor:
        import torch

        log_probs = torch.log_softmax(prediction, dim=-1)
        true_class = torch.take_along_dim(log_probs, target.long()[..., None], dim=-1)[..., 0]
        return -true_class * self.scale

    def numpy_loss_and_metrics(
        self, prediction: np.ndarray, target: np.ndarray, batch_shape: tuple[int, ...] = ()
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        true_class_log_prob = self._true_class_log_prob_numpy(prediction, target)
        correct_label_prob = np.exp(true_class_log_prob)
        metrics = {
            "accuracy": (correct_label_prob > 1.0 / self.num_classes).astype(np.float32),
            "correct_label_prob": correct_label_prob.astype(np.float32),
        }
        return -true_class_log_prob * self.scale, metrics


class MSELoss(LossFn):
    """Mean squared error over the last axis, divided by the blind-guess error ``mean(target_std**2)`` when known.

    Metric: ``error``, the Euclidean distance between prediction and target in target units times ``error_scale``.

    :param target_std: Standard deviation of the targets (scalar or per component). The best blind guess under the MSE
        is the target mean, whose expected loss is ``mean(target_std**2)``; ``None`` leaves the loss unnormalized.
    :param error_scale: Converts the ``error`` metric to the task's units, e.g. cm^3 per unit of a z-scored volume.
    """

    def __init__(self, target_std: float | np.ndarray | None = None, error_scale: float = 1.0):
        self.error_scale = error_scale
        if target_std is None:
            self.scale = 1.0
        else:
            blind_guess_loss = float(np.mean(np.asarray(target_std, dtype=np.float64) ** 2))
            if not blind_guess_loss > 0:
                raise ValueError(f"target_std must be positive to normalize the MSE, got {target_std!r}.")
            self.scale = 1.0 / blind_guess_loss

    def numpy(self, prediction: np.ndarray, target: np.ndarray, batch_shape: tuple[int, ...] = ()) -> np.ndarray:
        residual = np.asarray(prediction, dtype=np.float64) - np.asarray(target, dtype=np.float64)
        return np.mean(residual**2, axis=-1) * self.scale

    def torch(self, prediction: torch.Tensor, target: torch.Tensor, batch_shape: tuple[int, ...] = ()) -> torch.Tensor:
        return ((prediction - target) ** 2).mean(dim=-1) * self.scale

    def numpy_loss_and_metrics(
        self, prediction: np.ndarray, target: np.ndarray, batch_shape: tuple[int, ...] = ()
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        residual = np.asarray(prediction, dtype=np.float64) - np.asarray(target, dtype=np.float64)
        metrics = {"error": (np.linalg.norm(residual, axis=-1) * self.error_scale).astype(np.float32)}
        return np.mean(residual**2, axis=-1) * self.scale, metrics


class PoseLoss(MSELoss):
    """MSE on a planar pose encoded as ``(x / s, y / s, cos yaw, sin yaw)``, with the pose errors as metrics.

    Metrics: ``linear_error`` (cm) between the predicted and the true position, and ``angular_error`` (degrees)
    between the true yaw and the yaw ``atan2(sin, cos)`` of the prediction.

    :param position_scale: ``s``, the metres that one unit of the position components stands for.
    """

    def __init__(self, position_scale: float):
        super().__init__()
        self.position_scale = position_scale

    def numpy_loss_and_metrics(
        self, prediction: np.ndarray, target: np.ndarray, batch_shape: tuple[int, ...] = ()
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        loss, _ = super().numpy_loss_and_metrics(prediction, target, batch_shape)
        prediction, target = np.asarray(prediction, dtype=np.float64), np.asarray(target, dtype=np.float64)
        linear = np.linalg.norm(prediction[..., :2] - target[..., :2], axis=-1) * self.position_scale * 100
        yaw_difference = np.arctan2(prediction[..., 3], prediction[..., 2]) - np.arctan2(target[..., 3], target[..., 2])
        angular = np.abs(np.degrees(np.angle(np.exp(1j * yaw_difference))))
        return loss, {"linear_error": linear.astype(np.float32), "angular_error": angular.astype(np.float32)}


class ZeroLoss(LossFn):
    """The loss of tasks without a prediction (an empty prediction space): always 0."""

    def numpy(self, prediction: Any, target: Any, batch_shape: tuple[int, ...] = ()) -> np.ndarray:
        return np.zeros(batch_shape, dtype=np.float64)

    def torch(self, prediction: Any, target: Any, batch_shape: tuple[int, ...] = ()) -> torch.Tensor:
        import torch

        return torch.zeros(batch_shape)


class WeightedLoss(LossFn):
    """A loss whose target is ``{"target": t, "weight": w}`` and whose value is ``w * inner(prediction, t)``.

    This is how the sparse-label variants carry the per-step loss weight ``w_t`` (as ap_gym does): an algorithm that
    recomputes rewards from stored targets gets the weight with the target and needs no special case.
    """

    def __init__(self, inner: LossFn):
        self.inner = inner

    def numpy(self, prediction: Any, target: dict[str, Any], batch_shape: tuple[int, ...] = ()) -> np.ndarray:
        return self.inner.numpy(prediction, target["target"], batch_shape) * np.asarray(target["weight"])

    def torch(self, prediction: Any, target: dict[str, Any], batch_shape: tuple[int, ...] = ()) -> torch.Tensor:
        return self.inner.torch(prediction, target["target"], batch_shape) * target["weight"]

    def numpy_loss_and_metrics(
        self, prediction: Any, target: dict[str, Any], batch_shape: tuple[int, ...] = ()
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        # The metrics describe the prediction itself, so the weight applies to the loss only.
        loss, metrics = self.inner.numpy_loss_and_metrics(prediction, target["target"], batch_shape)
        return loss * np.asarray(target["weight"]), metrics
