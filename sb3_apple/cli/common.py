"""What the command lines share: their help formatter and the parsing of ``key=value`` overrides (no torch here,
so that env-only commands start fast)."""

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
