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

import math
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
    critic_norm: str  # of the critics' hidden layers: "batch_norm", "batch_renorm", "layer_norm" or "none"
    critic_input_norm: str | None = None  # of the critics' inputs; None: critic_norm
    critic_skip_connection: bool = True  # the authors' transformer critics have one, their LSTM critics none
    max_grad_norm: float = math.inf  # global gradient-norm clipping of every optimizer step (inf: none)
    lstm_hidden_dim: int = 64  # the LSTM ablation's cell (backbone="lstm")
    lstm_embedding_dims: tuple[int, ...] = (64, 64)  # its per-step ReLU MLP before the cell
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
    # (algorithm, has_vision): the transformer backbone
    ("sac", False): ApplePreset(5e-5, 5e-4, "constant", 0.0, 0.75, 4.0, 0.9, batch_size=32, critic_norm="none"),
    ("sac", True): ApplePreset(5e-4, 5e-5, "cosine", 0.15, 0.25, 1.5, 0.4, batch_size=8, critic_norm="batch_renorm"),
    ("crossq", False): ApplePreset(3e-4, 6e-5, "constant", 0.0, 0.25, 3.5, 0.45, batch_size=8, critic_norm="batch_norm"),
    ("crossq", True): ApplePreset(3e-4, 6e-5, "constant", 0.0, 0.25, 3.5, 0.45, batch_size=8, critic_norm="batch_norm"),
}


# The LSTM ablation (the authors' ``{sac,crossq}/lstm_{dense,vit}.yaml``, their own HEBO results): other learning
# rates, UTD schedules over the whole run, gradient clipping; critics without the residual, CrossQ's with LayerNorm
# in the hidden layers and BatchNorm on the inputs.
_LSTM = dict(critic_skip_connection=False)
LSTM_PRESETS: dict[tuple[str, bool], ApplePreset] = {
    ("sac", False): ApplePreset(
        1.432875888690191e-06, 2.4080346198693034e-04, "constant", 0.0, 2.324022838681513, 4.749407234489045, 1.0,
        batch_size=32, critic_norm="none", max_grad_norm=41.01203711786277, **_LSTM,
    ),
    ("sac", True): ApplePreset(
        1.8924232663732112e-04, 4.085511215266315e-04, "constant", 0.0, 0.3295780080523606, 0.4586235468898557, 0.5,
        batch_size=8, critic_norm="none", max_grad_norm=7989.072049990323, **_LSTM,
    ),
    ("crossq", False): ApplePreset(
        3.996343128179805e-06, 8.605766697725939e-05, "constant", 0.0, 3.1855833418690715, 0.6151014585301664, 1.0,
        batch_size=32, critic_norm="layer_norm", critic_input_norm="batch_norm", max_grad_norm=0.10003437013029032,
        **_LSTM,
    ),
    ("crossq", True): ApplePreset(
        1.0649358677717924e-05, 6.921291606875922e-06, "constant", 0.0, 1.4721575187452722, 3.008177767510731, 0.5,
        batch_size=8, critic_norm="layer_norm", critic_input_norm="batch_norm", max_grad_norm=6329.489931820099,
        **_LSTM,
    ),
}


def get_preset(algorithm: str, has_vision: bool, temporal_model: str = "transformer") -> ApplePreset:
    """The preset of an algorithm (``"sac"`` or ``"crossq"``), by whether the env has images and by the backbone's
    temporal model (the LSTM ablation has presets of its own where the authors tuned them)."""
    if algorithm not in ("sac", "crossq"):
        raise ValueError(f"No preset for algorithm {algorithm!r}; use 'sac' or 'crossq'.")
    if temporal_model == "lstm" and (algorithm, has_vision) in LSTM_PRESETS:
        return LSTM_PRESETS[(algorithm, has_vision)]
    return PRESETS[(algorithm, has_vision)]
