"""The paper's baselines and ablations on CircleSquare: random actions, the grid, PURE-RL, the LSTM backbone."""

import numpy as np
import pytest
import torch
from helpers import ALGORITHMS, SMALL, assert_trained, snapshot

import apple_envs  # noqa: F401
from sb3_apple import AppleCrossQ


def test_rnd_actions_ignore_the_observations_and_it_trains_the_predictor(tmp_path):
    from sb3_apple import AppleRND

    model = AppleRND("apple_envs/CircleSquare-v0", schedule_horizon=5000, **SMALL)
    observation = model.env.reset()
    zeros = {key: np.zeros_like(value) for key, value in observation.items()}
    np.random.seed(3)
    first, _ = model.predict(observation, deterministic=True)
    np.random.seed(3)
    second, _ = model.predict(zeros, deterministic=True)
    np.testing.assert_array_equal(first["action"], second["action"])  # the same draws, whatever was observed
    assert not np.allclose(first["prediction"], second["prediction"])  # while the predictor does look
    actor_before = [p.clone() for p in model.policy.actor_head.parameters()]
    head_before = [p.clone() for p in model.policy.prediction_head.parameters()]
    model.learn(160)
    assert all(torch.equal(a, b) for a, b in zip(actor_before, model.policy.actor_head.parameters(), strict=False))
    assert not all(torch.equal(a, b) for a, b in zip(head_before, model.policy.prediction_head.parameters(), strict=False))
    model.save(tmp_path / "rnd")
    assert not AppleRND.load(tmp_path / "rnd").trains_actor


@pytest.mark.slow
def test_lstm_backbone_trains():
    model = AppleCrossQ("apple_envs/CircleSquare-v0", backbone="lstm", schedule_horizon=5000, **SMALL)
    assert type(model.policy.backbone.temporal).__name__ == "LSTMTemporalModel"
    before = snapshot(model)
    model.learn(128)
    assert_trained(model, before)


def test_grid_path_covers_the_workspace():
    from sb3_apple.common.grid import grid_waypoints, point_along

    vertices = grid_waypoints(np.array([0.3, -0.6]), step_length=0.2, step_limit=100)
    np.testing.assert_array_equal(vertices[1], [1.0, -1.0])  # the closest corner first
    assert vertices[2][0] == 1.0 and vertices[2][1] == 1.0  # then vertically
    xs = np.unique(vertices[1:, 0])
    assert len(xs) >= 4 and xs.min() == -1.0 and xs.max() == 1.0  # columns from side to side
    path = np.array([point_along(vertices, d) for d in np.linspace(0, 20, 400)])
    # every point of a coarse grid of the workspace lies within half a column spacing of the path
    spacing = np.diff(xs).max()
    grid = np.stack(np.meshgrid(np.linspace(-1, 1, 9), np.linspace(-1, 1, 9)), axis=-1).reshape(-1, 2)
    distance = np.linalg.norm(grid[:, None] - path[None], axis=-1).min(axis=1)
    assert distance.max() <= spacing / 2 + 0.06


def test_grid_actions_ignore_what_is_sensed_and_it_trains(tmp_path):
    from sb3_apple import AppleGrid

    model = AppleGrid("apple_envs/CircleSquare-v0", schedule_horizon=5000, **SMALL)
    assert model.grid_step_length == pytest.approx(0.2) and model.grid_position_key == "glimpse_pos"
    observation = model.env.reset()
    blind = {**observation, "glimpse": np.zeros_like(observation["glimpse"])}
    seeing, _ = model.predict(observation, deterministic=True)
    not_seeing, _ = model.predict(blind, deterministic=True)
    np.testing.assert_allclose(seeing["action"], not_seeing["action"])
    corner = np.where(observation["glimpse_pos"] >= 0, 1.0, -1.0)
    heading = (corner - observation["glimpse_pos"]) * seeing["action"]
    assert np.all(heading >= -1e-6)  # the first moves head for the closest corner
    before = snapshot(model)  # the backbone and the prediction head only: the grid needs no actor or critic
    assert set(before) == {"backbone", "prediction_head"}
    model.learn(128)
    assert_trained(model, before)
    model.save(tmp_path / "grid")
    assert AppleGrid.load(tmp_path / "grid").grid_step_length == pytest.approx(0.2)


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_pure_rl_predicts_through_its_actions_and_never_trains_the_prediction_head(algorithm, tmp_path):
    model = algorithm("apple_envs/CircleSquare-v0", pure_rl=True, schedule_horizon=5000, **SMALL)
    assert model.policy.action_space.shape == (4,)  # 2 motion + 2 logits
    model.learn(160)
    assert model.replay_buffer.actions.shape[-1] == 4
    # the supervised loss never reached the prediction head (it is unused) or anything else
    assert all(p.grad is None for p in model.policy.prediction_head.parameters())
    assert "train/prediction_loss" not in model.logger.name_to_value
    observation = model.env.reset()
    action, _ = model.predict(observation, deterministic=True)
    assert action["action"].shape == (2, 2) and action["prediction"].shape == (2, 2)
    assert np.all(np.abs(action["prediction"]) <= 10.0)
    model.save(tmp_path / "pure")
    assert algorithm.load(tmp_path / "pure").pure_rl
