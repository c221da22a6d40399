"""What a user sees while an APPLE algorithm learns: ``learn(..., progress_bar=True)``.

SB3's bar draws only on a terminal, says nothing about what it trains, and estimates the time left from the env-step
rate, which jumps when the updates start at ``learning_starts`` and grows with the UTD schedule. This one labels the
run (algorithm, env, phase), shows the training accuracy and the update rate, and estimates the time left from the
two costs it has measured (acting per env step, and per critic update) and the updates the UTD schedule still makes.
On a terminal it is a tqdm bar; otherwise (a log file) it prints a plain line every ``print_every`` env steps.
"""

from __future__ import annotations

import sys
import time
from typing import TYPE_CHECKING, Any, TextIO

from stable_baselines3.common.callbacks import BaseCallback

if TYPE_CHECKING:
    from sb3_apple.common.off_policy import EpisodicOffPolicyAlgorithm


def format_seconds(seconds: float | None) -> str:
    if seconds is None:
        return "?"
    seconds = int(seconds)
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


class ProgressCallback(BaseCallback):
    """Progress of an off-policy APPLE run; see the module docstring.

    :param print_every: Env steps between plain lines when the output is not a terminal (default: 1/50 of the run,
        at least 1000).
    :param stream: Where to write (default ``sys.stdout``).
    """

    model: EpisodicOffPolicyAlgorithm  # type: ignore[assignment]

    def __init__(self, print_every: int | None = None, stream: TextIO | None = None):
        super().__init__()
        self.print_every = print_every
        self._every = 0  # env steps between plain lines in this run
        self.stream = stream or sys.stdout
        self._bar: Any = None

    def _on_training_start(self) -> None:
        model = self.model
        self._start_step, self._start_time = model.num_timesteps, time.perf_counter()
        self._start_updates, self._start_update_seconds = model.n_critic_updates, model.update_seconds
        self._end_step = model._total_timesteps
        vector_env = getattr(model.env, "env", model.env)  # the gymnasium vector env inside the SB3 adapter
        spec = getattr(vector_env, "spec", None)
        self._label = f"{type(model).__name__} {spec.id if spec is not None else type(vector_env).__name__}"
        self._every = self.print_every or max(1000, (self._end_step - self._start_step) // 50)
        self._next_print = self._start_step + self._every
        if self.stream.isatty():
            from tqdm import tqdm

            self._bar = tqdm(total=self._end_step, initial=self._start_step, desc=self._label, unit="step",
                             file=self.stream, dynamic_ncols=True,
                             # tqdm writes the postfix with a leading ", ": it follows the count
                             bar_format="{desc} {bar} {n_fmt}/{total_fmt}{postfix}")
        else:
            print(f"{self._label}: env steps {self._start_step:,} -> {self._end_step:,}", file=self.stream, flush=True)

    def status(self) -> dict[str, str]:
        """Phase, the training episodes' accuracy, env-step and update rates, the time taken and the estimated time
        left, as printed."""
        model = self.model
        steps = model.num_timesteps - self._start_step
        updates = model.n_critic_updates - self._start_updates
        update_seconds = model.update_seconds - self._start_update_seconds
        acting_seconds = time.perf_counter() - self._start_time - update_seconds
        remaining_steps = max(0, self._end_step - model.num_timesteps)
        eta = None
        if steps > 0:
            eta = acting_seconds / steps * remaining_steps
            remaining_updates = model.remaining_updates(self._end_step)
            if updates > 0:
                eta += update_seconds / updates * remaining_updates
            elif remaining_updates > 0:
                eta = None  # the updates have not started: their cost is not known yet
        accuracy = [episode["accuracy"][-1] for episode in model.episode_metrics if "accuracy" in episode]
        status = {"phase": "warm-up" if model.num_timesteps < model.learning_starts else "training"}
        if accuracy:  # of the last training episodes, at their final step (evaluations log their own)
            status["train acc"] = f"{sum(accuracy) / len(accuracy):.3f}"
        elapsed = time.perf_counter() - self._start_time
        status["steps/s"] = f"{steps / elapsed:.0f}" if elapsed > 0 else "-"
        status["updates/s"] = f"{updates / update_seconds:.1f}" if update_seconds > 0 else "-"
        status["elapsed"] = format_seconds(elapsed)
        status["eta"] = format_seconds(eta)
        return status

    def _on_step(self) -> bool:
        if self._bar is not None:
            self._bar.update(self.model.num_timesteps - self._bar.n)
            if self.model.num_timesteps >= self._next_print:
                self._next_print += max(1, self._every // 10)
                self._bar.set_postfix_str(self._fields(), refresh=False)
        elif self.model.num_timesteps >= self._next_print:
            self._next_print += self._every
            print(f"{self._label} {self.model.num_timesteps:,}/{self._end_step:,} {self._fields()}", file=self.stream,
                  flush=True)
        return True

    def _fields(self) -> str:
        return " ".join(f"{key} {value}" for key, value in self.status().items())

    def _on_training_end(self) -> None:
        if self._bar is not None:
            self._bar.set_postfix_str(self._fields(), refresh=False)
            self._bar.close()
