"""The paper's hyperparameters (Table "Hyperparameters determined by HEBO"), in one place.

A preset is chosen by the algorithm and by whether the observation has an image for the vision encoder; every field
can be overridden by the keyword of the same name when constructing the algorithm.

Where the paper and the authors' configuration differ, we follow the configuration the curves were produced with:

- AppleCrossQ uses its vision-encoder hyperparameters everywhere, as the paper's text and the authors' configs do
  (the table's "no vis.-enc." column for CrossQ is not what any published run used).
- The critic of SAC without a vision encoder has no normalization, SAC-ViT uses BatchRenorm and CrossQ BatchNorm
  (running-average decay 0.99), as the authors' configs set them.
- Batch sizes count whole episodes: 8 (32 for SAC without a vision encoder).
- The learning-rate schedules advance with optimizer updates, and vision buffers hold 1.25M transitions per env, as
  in the authors' code (docs/fidelity.md lists every such choice).

Training runs on ``DEFAULT_N_ENVS`` parallel envs, as the paper's experiments do.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any

DEFAULT_N_ENVS = 4


@dataclass(frozen=True)
class ApplePreset:
    """Hyperparameters of one algorithm/encoder combination (see the module docstring for their sources)."""

    actor_learning_rate: float
    critic_learning_rate: float
    lr_schedule: str  # "constant" or "cosine"
    lr_warmup_fraction: float
    initial_utd: float
    final_utd: float
    utd_ramp_fraction: float
    batch_size: int  # episodes per update
    critic_norm: str  # "batch_renorm" or "none"
    learning_starts: int = 5000
    gamma: float = 0.99
    tau: float = 0.005
    weight_decay: float = 1e-4
    critic_hidden_dim: int = 256
    policy_delay: int = 2  # critic updates per round of actor updates
    actor_steps_per_round: int = 2  # actor/prediction/temperature steps after every policy_delay-th critic update
    # The authors' vision runs keep 1.25M transitions per env stream (4 streams); without vision, the whole run.
    vision_buffer_size_per_env: int = 1_250_000
    # What the learning-rate schedule's progress counts: "updates" (optimizer updates over those of the whole run, the
    # authors' code) or "env_steps" (env steps over the schedule horizon).
    lr_schedule_unit: str = "updates"

    def override(self, **overrides: Any) -> ApplePreset:
        known = {field.name for field in fields(self)}
        unknown = set(overrides) - known
        if unknown:
            raise TypeError(f"Unknown preset keys {sorted(unknown)}; the keys are {sorted(known)}.")
        return replace(self, **overrides)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


PRESETS: dict[tuple[str, bool], ApplePreset] = {
    # (algorithm, has_vision)
    ("sac", False): ApplePreset(5e-5, 5e-4, "constant", 0.0, 0.75, 4.0, 0.9, batch_size=32, critic_norm="none"),
    ("sac", True): ApplePreset(5e-4, 5e-5, "cosine", 0.15, 0.25, 1.5, 0.4, batch_size=8, critic_norm="batch_renorm"),
    ("crossq", False): ApplePreset(3e-4, 6e-5, "constant", 0.0, 0.25, 3.5, 0.45, batch_size=8, critic_norm="batch_norm"),
    ("crossq", True): ApplePreset(3e-4, 6e-5, "constant", 0.0, 0.25, 3.5, 0.45, batch_size=8, critic_norm="batch_norm"),
}


def get_preset(algorithm: str, has_vision: bool) -> ApplePreset:
    try:
        return PRESETS[(algorithm, has_vision)]
    except KeyError:
        raise ValueError(f"No preset for algorithm {algorithm!r}; use 'sac' or 'crossq'.") from None
