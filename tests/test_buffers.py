"""The episode replay buffer: storage, growth, capacity checks, and its checksummed files."""


import gymnasium as gym
import numpy as np
import pytest
import torch
from helpers import SMALL, TACTILE_SPACE, tactile_layout

import apple_envs  # noqa: F401
from sb3_apple import AppleCrossQ
from sb3_apple.common.buffers import EpisodeReplayBuffer
from sb3_apple.common.prediction import TargetLayout


def test_replay_buffer_save_load(tmp_path):
    model = AppleCrossQ("apple_envs/CircleSquare-v0", **SMALL)
    model.learn(64)
    model.save_replay_buffer(tmp_path / "buffer")
    fresh = AppleCrossQ("apple_envs/CircleSquare-v0", **SMALL)
    fresh.load_replay_buffer(tmp_path / "buffer")
    assert fresh.replay_buffer.size() == model.replay_buffer.size()
    used = fresh.replay_buffer.allocated_episodes  # a loaded buffer holds the slots written so far, and grows on
    torch.testing.assert_close(fresh.replay_buffer.base_rewards, model.replay_buffer.base_rewards[:used])


def test_buffer_files_hold_the_filled_part_and_refuse_damage_and_pickles(tmp_path):
    import pickle

    model = AppleCrossQ("apple_envs/CircleSquare-v0", **SMALL, buffer_size=100_000)
    model.learn(64)
    path = model.save_replay_buffer(tmp_path / "buffer")
    capacity_bytes = model.replay_buffer.bytes_per_transition() * model.replay_buffer.capacity * 16
    assert path.stat().st_size < capacity_bytes / 100  # a few episodes of a buffer with room for 6,250
    fresh = AppleCrossQ("apple_envs/CircleSquare-v0", **SMALL)
    fresh.load_replay_buffer(path)
    for name, tensor in fresh.replay_buffer._storage().items():
        torch.testing.assert_close(tensor, model.replay_buffer._storage()[name][: len(tensor)])
    assert fresh.replay_buffer.sample(4).actions.shape == (4, 16, 2)

    damaged = bytearray(path.read_bytes())
    damaged[len(damaged) // 2] ^= 0xFF  # one flipped byte inside the stored arrays
    (tmp_path / "damaged.npz").write_bytes(bytes(damaged))
    with pytest.raises(ValueError, match=r"damaged.npz"):
        fresh.load_replay_buffer(tmp_path / "damaged.npz")

    marker = tmp_path / "code_ran"

    class Payload:
        def __reduce__(self):
            return (marker.write_text, ("yes",))

    (tmp_path / "crafted.pkl").write_bytes(pickle.dumps(Payload()))
    with pytest.raises(ValueError, match=r"pickled buffer can run code.*trusted=True"):
        fresh.load_replay_buffer(tmp_path / "crafted.pkl")
    assert not marker.exists()
    with pytest.raises(ValueError, match="another env"):
        AppleCrossQ("apple_envs/CircleSquareHideAndSeek-v0", **SMALL).load_replay_buffer(path)


def test_episode_buffer_round_trip_and_size():
    buffer = EpisodeReplayBuffer(4 * 16 * 3, TACTILE_SPACE, 2, tactile_layout(), 16, n_envs=2)
    # 32x32x3 images stay uint8: 3072 B per step, plus the final observation of each episode (1/16 more) and < 64 B
    # of positions, action, reward, target, weight and flags
    assert buffer.bytes_per_transition() < 3072 * 17 / 16 + 64
    episodes = [[TACTILE_SPACE.sample() for _ in range(17)] for _ in range(2)]
    for t in range(16):
        done = np.full(2, t == 15)
        buffer.add(
            observations={key: np.stack([episodes[e][t][key] for e in range(2)]) for key in TACTILE_SPACE.spaces},
            actions=np.full((2, 2), t / 16, np.float32),
            base_rewards=np.array([-t, t], np.float32),
            targets=np.array([3, 7]),
            weights=np.array([float(t == 15)] * 2, np.float32),
            terminated=done,
            dones=done,
            terminal_observations={e: episodes[e][16] for e in range(2)} if t == 15 else {},
        )
    assert buffer.num_episodes == 2 and buffer.size() == 32
    batch = buffer.sample(16)
    assert batch.observations["sensor_img"].dtype == torch.uint8
    assert batch.observations["sensor_img"].shape == (16, 17, 32, 32, 3)
    for i in range(16):
        env = 0 if batch.targets[i, 0] == 3 else 1
        np.testing.assert_array_equal(batch.observations["sensor_img"][i].numpy(), [o["sensor_img"] for o in episodes[env]])
        assert batch.base_rewards[i, 5] == (-5 if env == 0 else 5)
    assert batch.terminated[:, -1].all() and not batch.terminated[:, :-1].any()
    assert batch.mask.all() and batch.weights[:, -1].eq(1).all() and batch.weights[:, :-1].eq(0).all()
    with pytest.raises(ValueError, match="buffer_size"):
        EpisodeReplayBuffer(16, TACTILE_SPACE, 2, tactile_layout(), 16, n_envs=2)


def test_replay_buffer_knows_its_size_and_refuses_one_that_cannot_fit(monkeypatch):
    from sb3_apple.common import buffers
    from sb3_apple.common.prediction import TargetLayout

    env = gym.make_vec("TactileMNIST-v0", num_envs=1)
    vector_env = env.unwrapped
    layout = TargetLayout(env.single_action_space["prediction"], vector_env.single_prediction_target_space,
                          vector_env.loss_fn)
    args = (env.single_observation_space, 3, layout, 16, 2)
    buffer = buffers.EpisodeReplayBuffer(2000, *args)
    assert buffer.required_bytes == sum(t.nbytes for t in buffer._storage().values())
    monkeypatch.setattr(buffers, "available_memory", lambda device: 10 * 2**30)
    with pytest.raises(ValueError, match=r"5,000,000 transitions needs 15\.\d GiB on cpu, which has 10\.0 GiB free"):
        buffers.EpisodeReplayBuffer(5_000_000, *args)


def test_replay_buffer_grows_as_episodes_arrive_and_keeps_them(tmp_path):
    steps = 4
    space = gym.spaces.Dict({"x": gym.spaces.Box(-1, 1, (3,), np.float32)})
    layout = TargetLayout(gym.spaces.Box(-np.inf, np.inf, (2,)), gym.spaces.Discrete(2), tactile_layout().loss_fn)
    buffer = EpisodeReplayBuffer(40 * steps, space, 1, layout, steps, n_envs=2, initial_episodes=8)
    assert (buffer.allocated_episodes, buffer.capacity) == (8, 40)
    assert buffer.required_bytes > 4 * sum(t.nbytes for t in buffer._storage().values())  # capacity, not allocation

    def episode(index):  # two envs write episodes 2i and 2i+1, every value naming its episode
        for t in range(steps):
            values = np.array([[2 * index], [2 * index + 1]], np.float32)
            buffer.add({"x": np.repeat(values, 3, axis=1)}, values, values[:, 0], np.zeros(2, np.int64), np.ones(2),
                       np.full(2, t == steps - 1), np.full(2, t == steps - 1),
                       {e: {"x": np.full(3, values[e, 0], np.float32)} for e in range(2)})

    for index in range(10):  # 20 episodes: two doublings, 8 -> 16 -> 32 slots
        episode(index)
        if index == 5:
            buffer.save(tmp_path / "buffer")  # a save between doublings must not stop the growth
    assert buffer.allocated_episodes == 32 and buffer.num_episodes == 20
    stored = buffer.episodes(buffer.finished_slots())
    assert sorted(stored.actions[:, 0, 0].tolist()) == list(range(20))  # nothing lost in a doubling
    assert torch.all(stored.observations["x"] == stored.actions[:, :1, :1])  # rows moved whole
    assert buffer.episodes(buffer.newest_finished_slots(3)).actions[:, 0, 0].tolist() == [19, 18, 17]
    for index in range(10, 30):  # wraps at the capacity of 40 episodes, and grows no further
        episode(index)
    assert buffer.allocated_episodes == 40 and buffer.num_episodes == 40 - 2  # two slots hold the running episodes
    assert sorted(buffer.episodes(buffer.finished_slots()).actions[:, 0, 0].tolist()) == list(range(22, 60))
    assert buffer.episodes(buffer.newest_finished_slots(3)).actions[:, 0, 0].tolist() == [59, 58, 57]  # ring order
