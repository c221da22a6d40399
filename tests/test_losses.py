import math

import numpy as np
import pytest
import torch

from apple_envs.losses import CrossEntropyLoss, MSELoss, WeightedLoss, ZeroLoss


@pytest.mark.parametrize("batch_shape", [(), (7,), (3, 5)])
@pytest.mark.parametrize("num_classes", [2, 10])
def test_cross_entropy_numpy_and_torch_agree(batch_shape, num_classes):
    rng = np.random.default_rng(0)
    logits = rng.normal(scale=3.0, size=(*batch_shape, num_classes))
    target = rng.integers(0, num_classes, size=batch_shape)
    loss_fn = CrossEntropyLoss(num_classes)
    numpy_loss = loss_fn.numpy(logits, target, batch_shape)
    torch_loss = loss_fn.torch(torch.tensor(logits), torch.tensor(target), batch_shape)
    assert numpy_loss.shape == batch_shape
    np.testing.assert_allclose(torch_loss.numpy(), numpy_loss, atol=1e-6)
    # float32 inputs, as the algorithms use them, agree to the same tolerance
    torch32 = loss_fn.torch(torch.tensor(logits, dtype=torch.float32), torch.tensor(target), batch_shape)
    np.testing.assert_allclose(torch32.numpy(), numpy_loss, atol=1e-6, rtol=1e-6)


def test_cross_entropy_is_normalized_and_matches_its_definition():
    loss_fn = CrossEntropyLoss(10)
    assert loss_fn.numpy(np.zeros(10), np.int64(3)) == pytest.approx(1.0)
    logits = np.array([2.0, -1.0, 0.5])
    expected = -math.log(math.exp(0.5) / sum(math.exp(v) for v in logits)) / math.log(3)
    assert CrossEntropyLoss(3).numpy(logits, np.int64(2)) == pytest.approx(expected)


def test_cross_entropy_torch_is_differentiable():
    logits = torch.randn(4, 6, 3, dtype=torch.float64, requires_grad=True)
    target = torch.randint(0, 3, (4, 6))
    assert torch.autograd.gradcheck(lambda x: CrossEntropyLoss(3).torch(x, target, (4, 6)), (logits,))


def test_cross_entropy_metrics_count_correct_above_one_over_k():
    loss_fn = CrossEntropyLoss(3)
    # p(true) slightly above 1/3 is correct even though another class is more likely
    logits = np.log(np.array([[0.34, 0.66, 0.0001], [0.33, 0.34, 0.33]]))
    _, metrics = loss_fn.numpy_loss_and_metrics(logits, np.array([0, 0]), (2,))
    np.testing.assert_array_equal(metrics["accuracy"], [1.0, 0.0])
    np.testing.assert_allclose(metrics["correct_label_prob"], [0.34 / 1.0001, 0.33], rtol=1e-4)


def test_mse_numpy_torch_normalization_and_error_metric():
    rng = np.random.default_rng(1)
    prediction, target = rng.normal(size=(2, 5, 4))
    loss_fn = MSELoss(target_std=np.array([1.0, 2.0, 1.0, 2.0]))
    numpy_loss, metrics = loss_fn.numpy_loss_and_metrics(prediction, target, (5,))
    np.testing.assert_allclose(numpy_loss, np.mean((prediction - target) ** 2, axis=-1) / 2.5)
    torch_loss = loss_fn.torch(torch.tensor(prediction), torch.tensor(target), (5,))
    np.testing.assert_allclose(torch_loss.numpy(), numpy_loss, atol=1e-6)
    np.testing.assert_allclose(metrics["error"], np.linalg.norm(prediction - target, axis=-1), rtol=1e-6)
    with pytest.raises(ValueError, match="target_std"):
        MSELoss(target_std=0.0)


def test_weighted_and_zero_loss():
    inner = CrossEntropyLoss(2)
    logits = np.array([[1.0, -1.0], [0.0, 2.0]])
    target = {"target": np.array([1, 1]), "weight": np.array([0.0, 1.0], dtype=np.float32)}
    loss, metrics = WeightedLoss(inner).numpy_loss_and_metrics(logits, target, (2,))
    np.testing.assert_allclose(loss, inner.numpy(logits, target["target"]) * [0.0, 1.0])
    assert metrics["accuracy"].tolist() == [0.0, 1.0]  # metrics are not weighted
    torch_target = {key: torch.tensor(value) for key, value in target.items()}
    np.testing.assert_allclose(WeightedLoss(inner).torch(torch.tensor(logits), torch_target).numpy(), loss, atol=1e-6)
    assert ZeroLoss().numpy(None, None, (3,)).shape == (3,)
    assert ZeroLoss().torch(None, None, (3,)).shape == (3,)
