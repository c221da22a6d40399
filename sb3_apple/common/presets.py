"""The paper's hyperparameters (Table "Hyperparameters determined by HEBO"), in one place.

A preset is chosen by the algorithm and by whether the observation has an image for the vision encoder; every field
can be overridden by the keyword of the same name when constructing the algorithm.

Where the paper and the authors' configuration differ, we follow the configuration the curves were produced with:

- AppleCrossQ uses its vision-encoder hyperparameters everywhere, as the paper's text and the authors' configs do
  (the table's "no vis.-enc." column for CrossQ is not what any published run used).
- The critic of SAC without a vision encoder has no normalization, SAC-ViT uses BatchRenorm (on the joined input and
  the hidden layers) and CrossQ BatchNorm (running-average decay 0.99; on h and a apart too), as the authors' configs
  set them.
- Batch sizes count whole episodes: 8 (32 for SAC without a vision encoder).
- The learning-rate schedules advance with optimizer updates, and vision buffers hold 1.25M transitions per env, as
  in the authors' code (docs/fidelity.md lists every such choice).

Training runs on ``DEFAULT_N_ENVS`` parallel envs, as the paper's experiments do.
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Literal, get_args, get_origin, get_type_hints

DEFAULT_N_ENVS = 4

# The string choices of a preset, checked once when a preset is made (ApplePreset.__post_init__).
LRSchedule = Literal["constant", "cosine"]
CriticNorm = Literal["batch_norm", "batch_renorm", "layer_norm", "none"]
TargetPass = Literal["train", "eval"]
HiddenNormStatistics = Literal["batch", "running"]
LRScheduleUnit = Literal["updates", "env_steps"]
TemperatureLoss = Literal["alpha", "log_alpha"]


@dataclass(frozen=True, kw_only=True)
class ApplePreset:
    """Hyperparameters of one algorithm/encoder combination (see the module docstring for their sources)."""

    actor_learning_rate: float  # of the actor/prediction optimizer (backbone, actor and prediction heads)
    critic_learning_rate: float  # of the critic optimizer (backbone, Q-networks) and the entropy temperature
    lr_schedule: LRSchedule  # "constant" or "cosine" (linear warm-up, then cosine decay to 0 at the end of the run)
    lr_warmup_fraction: float  # share of the run that the cosine schedule's warm-up takes
    initial_utd: float  # critic updates per env step at the start of the run
    final_utd: float  # ... at the end of the ramp, and after it
    utd_ramp_fraction: float  # share of the run over which the UTD ratio ramps linearly from initial to final
    batch_size: int  # episodes per update
    critic_norm: CriticNorm  # of the critics' hidden layers: "batch_norm", "batch_renorm", "layer_norm" or "none"
    critic_input_norm: CriticNorm | None = None  # of the critics' inputs; None: critic_norm
    critic_skip_connection: bool = True  # the authors' transformer critics have one, their LSTM critics none
    # Which backbone pass the critic step takes the reward's predictions and the next actions from: "train" (the
    # critic's own training pass, dropout included: the authors' `compute_targets_in_train_mode: true`) or "eval" (a
    # second pass in evaluation mode, without dropout: their `compute_targets_in_train_mode: false`).
    target_pass: TargetPass = "train"
    # What the critics' hidden batch norms normalize by in the actor loss: "batch" (the authors' critic never puts
    # them in evaluation mode) or "running" (their running statistics, as the input norms do).
    critic_hidden_norm_statistics: HiddenNormStatistics = "batch"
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
    lr_schedule_unit: LRScheduleUnit = "updates"
    # The entropy temperature's loss: "alpha", exp(log_alpha) * (H - H_target) (the authors' code, as in the SAC
    # paper), or "log_alpha", log_alpha * (H - H_target) (SB3's), whose gradient lacks the factor alpha.
    temperature_loss: TemperatureLoss = "alpha"

    def __post_init__(self) -> None:
        for name, choices in _string_choices().items():
            value = getattr(self, name)
            if value not in choices:
                raise ValueError(f"{name} must be one of {choices}, got {value!r}.")
        for name in ("batch_size", "learning_starts", "critic_hidden_dim", "policy_delay", "actor_steps_per_round",
                     "lstm_hidden_dim", "vision_buffer_size_per_env"):
            if getattr(self, name) < (0 if name == "learning_starts" else 1):
                raise ValueError(f"{name} must be a positive count, got {getattr(self, name)!r}.")
        for name in ("lr_warmup_fraction", "utd_ramp_fraction", "gamma", "tau"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1], got {getattr(self, name)!r}.")
        if self.initial_utd < 0 or self.final_utd < 0:
            raise ValueError(f"The UTD ratios must not be negative, got {self.initial_utd} -> {self.final_utd}.")

    def override(self, **overrides: Any) -> ApplePreset:
        known = {field.name for field in fields(self)}
        unknown = set(overrides) - known
        if unknown:
            raise TypeError(
                f"Unknown keyword arguments {sorted(unknown)}: neither a constructor argument nor a field of the "
                f"preset (ApplePreset), whose fields are {sorted(known)}."
            )
        return replace(self, **overrides)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@functools.cache
def _string_choices() -> dict[str, tuple[Any, ...]]:
    """The allowed values of every field typed as a ``Literal`` (or a ``Literal`` or ``None``)."""
    choices = {}
    for name, hint in get_type_hints(ApplePreset).items():
        options = get_args(hint) if get_origin(hint) is Literal else ()
        for member in () if options else get_args(hint):  # X | None
            if get_origin(member) is Literal:
                options = (*get_args(member), None)
        if options:
            choices[name] = options
    return choices


# CrossQ runs its vision-encoder hyperparameters with and without images (see the module docstring).
_CROSSQ = ApplePreset(
    actor_learning_rate=3e-4, critic_learning_rate=6e-5, lr_schedule="constant", lr_warmup_fraction=0.0,
    initial_utd=0.25, final_utd=3.5, utd_ramp_fraction=0.45, batch_size=8, critic_norm="batch_norm",
)
PRESETS: dict[tuple[str, bool], ApplePreset] = {
    # (algorithm, has_vision): the transformer backbone
    ("sac", False): ApplePreset(
        actor_learning_rate=5e-5, critic_learning_rate=5e-4, lr_schedule="constant", lr_warmup_fraction=0.0,
        initial_utd=0.75, final_utd=4.0, utd_ramp_fraction=0.9, batch_size=32, critic_norm="none",
    ),
    ("sac", True): ApplePreset(
        actor_learning_rate=5e-4, critic_learning_rate=5e-5, lr_schedule="cosine", lr_warmup_fraction=0.15,
        initial_utd=0.25, final_utd=1.5, utd_ramp_fraction=0.4, batch_size=8, critic_norm="batch_renorm",
        critic_input_norm="none",  # BatchRenorm normalizes the joined input only (sac.yaml's state and action norms)
    ),
    ("crossq", False): _CROSSQ,
    ("crossq", True): _CROSSQ,
}


# The LSTM ablation (the authors' ``{sac,crossq}/lstm_{dense,vit}.yaml``, their own HEBO results): other learning
# rates, UTD schedules over the whole run, gradient clipping; critics without the residual, CrossQ's with LayerNorm
# in the hidden layers and BatchNorm on the inputs.
LSTM_PRESETS: dict[tuple[str, bool], ApplePreset] = {
    ("sac", False): ApplePreset(
        actor_learning_rate=1.432875888690191e-06, critic_learning_rate=2.4080346198693034e-04,
        lr_schedule="constant", lr_warmup_fraction=0.0,
        initial_utd=2.324022838681513, final_utd=4.749407234489045, utd_ramp_fraction=1.0,
        batch_size=32, critic_norm="none", max_grad_norm=41.01203711786277, critic_skip_connection=False,
    ),
    ("sac", True): ApplePreset(
        actor_learning_rate=1.8924232663732112e-04, critic_learning_rate=4.085511215266315e-04,
        lr_schedule="constant", lr_warmup_fraction=0.0,
        initial_utd=0.3295780080523606, final_utd=0.4586235468898557, utd_ramp_fraction=0.5,
        batch_size=8, critic_norm="none", max_grad_norm=7989.072049990323, critic_skip_connection=False,
    ),
    ("crossq", False): ApplePreset(
        actor_learning_rate=3.996343128179805e-06, critic_learning_rate=8.605766697725939e-05,
        lr_schedule="constant", lr_warmup_fraction=0.0,
        initial_utd=3.1855833418690715, final_utd=0.6151014585301664, utd_ramp_fraction=1.0,
        batch_size=32, critic_norm="layer_norm", critic_input_norm="batch_norm", max_grad_norm=0.10003437013029032,
        critic_skip_connection=False,
    ),
    ("crossq", True): ApplePreset(
        actor_learning_rate=1.0649358677717924e-05, critic_learning_rate=6.921291606875922e-06,
        lr_schedule="constant", lr_warmup_fraction=0.0,
        initial_utd=1.4721575187452722, final_utd=3.008177767510731, utd_ramp_fraction=0.5,
        batch_size=8, critic_norm="layer_norm", critic_input_norm="batch_norm", max_grad_norm=6329.489931820099,
        critic_skip_connection=False,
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
