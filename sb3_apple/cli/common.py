"""What the command lines share: their help formatter, the options of a training run and the parsing of
``key=value`` overrides (no torch here, so that env-only commands start fast)."""

from __future__ import annotations

import argparse
import ast
from typing import Any


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """The scripts' help: the module docstring as written, and every option's default (unless it has none, or its
    help says what it is)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None or action.required or "default" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of how a run is evaluated, checkpointed and configured, which ``train`` and ``reproduce`` share
    (read back by :func:`parse_overrides` for ``--override`` and ``--env-kwargs``)."""
    parser.add_argument("--eval-every", type=int, default=5000, help="env steps between evaluations")
    parser.add_argument("--eval-episodes", type=int, default=200, help="episodes per evaluation")
    parser.add_argument("--checkpoint-every", type=int, default=5000, help="env steps between checkpoints")
    parser.add_argument("--override", nargs="*", default=[],
                        help="preset fields or other constructor arguments of the algorithm, as Python literals, e.g. "
                             "learning_starts=1000 or 'transformer_kwargs={\"eval_attention_dropout\": True}'")
    parser.add_argument("--env-kwargs", nargs="*", default=[],
                        help="arguments of the training and evaluation envs, e.g. digits=sklearn or "
                             "mnist_dir=path/to/MNIST/raw (TactileMNIST's digit set); a run resumes only with the ones "
                             "it started with")


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    """``["learning_starts=64", "batch_size=4"]`` -> ``{"learning_starts": 64, "batch_size": 4}`` (a value that is
    no Python literal, such as a path, stays a string)."""
    overrides = {}
    for pair in pairs:
        key, _, value = pair.partition("=")
        try:
            overrides[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            overrides[key] = value
    return overrides
