"""``python -m sb3_apple``: the command line (see :mod:`sb3_apple.cli`)."""

from sb3_apple.cli import main

main()
