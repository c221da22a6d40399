"""The command line: ``sb3-apple <command> ...`` (or ``python -m sb3_apple <command> ...``).

Each command is a module of this package with a ``main(argv, prog)``; this module only names them, so that
``sb3-apple --help`` answers without importing torch or the algorithms.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from sb3_apple.cli.common import HelpFormatter

# name -> (module, one line of help)
COMMANDS = {
    "train": ("sb3_apple.cli.train", "train (or resume) one run with evaluations and checkpoints"),
    "reproduce": ("sb3_apple.cli.reproduce", "train a (method, seed) grid and set its curves beside the paper's"),
    "report": ("sb3_apple.cli.reproduce", "file, draw and summarize a grid's curves as they stand (trains nothing)"),
    "tune": ("sb3_apple.cli.tune", "search a method's hyperparameters with Optuna (the tune extra)"),
    "video": ("sb3_apple.cli.video", "record a model's (or a freshly trained one's) episodes as a GIF"),
    "glances": ("sb3_apple.cli.glances", "plot a saved model's accuracy per glance beside the paper's"),
}


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    width = max(map(len, COMMANDS))
    parser = argparse.ArgumentParser(
        prog="sb3-apple",
        description="APPLE (Active Perception Policy Learning) on Stable-Baselines3: train runs, reproduce the "
        "paper's curves, record videos.",
        epilog="commands:\n" + "\n".join(f"  {name:<{width}}  {text}" for name, (_, text) in COMMANDS.items())
        + "\n\n`sb3-apple <command> --help` lists a command's options.",
        formatter_class=HelpFormatter,
    )
    parser.add_argument("command", choices=sorted(COMMANDS), metavar="command", help="one of the commands below")
    parser.add_argument("arguments", nargs=argparse.REMAINDER, help="the command's options")
    args = parser.parse_args(argv[:1])
    module = importlib.import_module(COMMANDS[args.command][0])
    rest = argv[1:]
    if args.command == "report":
        rest = ["--report", *rest]
    module.main(rest, prog=f"sb3-apple {args.command}")
