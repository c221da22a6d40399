"""The paper's presets and the schedules they set."""

import inspect
import re

import pytest

import apple_envs  # noqa: F401
from sb3_apple.common.presets import get_preset
from sb3_apple.common.schedules import (
    UpdateAccumulator,
    learning_rate_factor,
    linear_ramp,
    summed_learning_rate,
    updates_by,
)


def test_schedules():
    assert linear_ramp(0.25, 3.5, 0.45, 0.0) == 0.25
    assert linear_ramp(0.25, 3.5, 0.45, 0.225) == pytest.approx(1.875)
    assert linear_ramp(0.25, 3.5, 0.45, 0.9) == 3.5
    assert learning_rate_factor("constant", 0.7) == 1.0
    assert learning_rate_factor("cosine", 0.075, 0.15) == pytest.approx(0.5)
    assert learning_rate_factor("cosine", 0.15, 0.15) == pytest.approx(1.0)
    assert learning_rate_factor("cosine", 0.575, 0.15) == pytest.approx(0.5)
    assert learning_rate_factor("cosine", 1.0, 0.15) == pytest.approx(0.0)
    with pytest.raises(ValueError, match="schedule"):
        learning_rate_factor("step", 0.5)
    accumulator = UpdateAccumulator()
    # UTD 0.25 with 4 envs: one update per vector step; UTD 0.3: fractions carry over
    assert [accumulator.updates_for(4, 0.25) for _ in range(3)] == [1, 1, 1]
    assert sum(accumulator.updates_for(1, 0.3) for _ in range(10)) == 3


def test_the_summed_learning_rate_follows_the_schedules():
    """Constant rates sum to rate x steps; a warm-up from 0 over the run's updates sums to a parabola in the updates."""
    horizon = 1_000_000
    crossq = get_preset("crossq", True)  # constant rates, UTD ramping from 0.25
    updates = updates_by(crossq, 300_000, horizon) - updates_by(crossq, crossq.learning_starts, horizon)
    assert summed_learning_rate(crossq, 300_000, horizon) == pytest.approx(crossq.actor_learning_rate * updates)
    assert summed_learning_rate(crossq, 300_000, horizon, "critic") == pytest.approx(crossq.critic_learning_rate * updates)
    # Twice the steps per update (one actor step per critic update -> two) is twice the sum
    doubled = crossq.override(actor_steps_per_round=4)
    assert summed_learning_rate(doubled, 300_000, horizon) == pytest.approx(2 * crossq.actor_learning_rate * updates)
    assert summed_learning_rate(crossq, 1000, horizon) == 0.0  # before learning_starts nothing has stepped

    sac = get_preset("sac", True).override(initial_utd=1.0, final_utd=1.0, learning_starts=0)
    warm_up_updates = sac.lr_warmup_fraction * horizon  # UTD 1: updates are env steps
    for step in (0.3 * warm_up_updates, warm_up_updates):
        expected = sac.actor_learning_rate * step**2 / (2 * warm_up_updates)
        assert summed_learning_rate(sac, step, horizon) == pytest.approx(expected, rel=1e-4)
    with pytest.raises(ValueError, match="'actor' or 'critic'"):
        summed_learning_rate(sac, 1000, horizon, "prediction")


def test_presets_follow_the_paper():
    crossq = get_preset("crossq", has_vision=False)
    assert (crossq.actor_learning_rate, crossq.critic_learning_rate) == (3e-4, 6e-5)
    assert (crossq.initial_utd, crossq.final_utd, crossq.utd_ramp_fraction, crossq.batch_size) == (0.25, 3.5, 0.45, 8)
    sac = get_preset("sac", has_vision=False)
    assert (sac.initial_utd, sac.final_utd, sac.utd_ramp_fraction, sac.batch_size) == (0.75, 4.0, 0.9, 32)
    sac_vit = get_preset("sac", has_vision=True)
    assert (sac_vit.lr_schedule, sac_vit.lr_warmup_fraction, sac_vit.final_utd) == ("cosine", 0.15, 1.5)
    for preset in (crossq, sac, sac_vit):
        assert (preset.learning_starts, preset.gamma, preset.weight_decay) == (5000, 0.99, 1e-4)
    assert crossq.override(batch_size=4).batch_size == 4
    with pytest.raises(TypeError, match="batch_sise"):
        crossq.override(batch_sise=4)


@pytest.mark.parametrize(
    ("overrides", "error", "message"),
    [
        ({"critic_norm": "batchnorm"}, ValueError, r"critic_norm must be one of \('batch_norm', 'batch_renorm'"),
        ({"critic_input_norm": "bn"}, ValueError, "critic_input_norm must be one of"),
        ({"lr_schedule_unit": "steps"}, ValueError, r"lr_schedule_unit must be one of \('updates', 'env_steps'\)"),
        ({"batch_size": 0}, ValueError, "batch_size must be a positive count"),
        ({"utd_ramp_fraction": 1.5}, ValueError, r"utd_ramp_fraction must lie in \[0, 1\]"),
        ({"final_utd": -1.0}, ValueError, "UTD ratios must not be negative"),
        ({"batchsize": 8}, TypeError, r"Unknown keyword arguments \['batchsize'\].*'batch_size'"),
    ],
)
def test_a_preset_refuses_what_it_cannot_run_when_it_is_made(overrides, error, message):
    with pytest.raises(error, match=message):
        get_preset("crossq", has_vision=False).override(**overrides)
    assert get_preset("crossq", has_vision=False).override(critic_input_norm=None).critic_input_norm is None


@pytest.mark.parametrize("name", ["AppleSAC", "AppleCrossQ", "ApplePPO", "HAM", "AppleGrid"])
def test_every_constructor_argument_is_documented_in_the_class_or_its_constructor(name):
    import sb3_apple

    algorithm = getattr(sb3_apple, name)
    arguments = set(inspect.signature(algorithm.__init__).parameters) - {"self", "_init_setup_model", "policy"}
    documented = set(re.findall(r":param (\w+):", (algorithm.__doc__ or "") + (algorithm.__init__.__doc__ or "")))
    assert arguments == documented, f"{name}: undocumented {arguments - documented}, stale {documented - arguments}"
