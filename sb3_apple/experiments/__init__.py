"""Running the paper's experiments, the library behind the command line (:mod:`sb3_apple.cli`):

- :mod:`~sb3_apple.experiments.methods`: the paper's method names (its data folders) -> algorithm, arguments and env
  variant;
- :mod:`~sb3_apple.experiments.training`: train (or resume) one run with periodic evaluation and atomic checkpoints,
  writing ``curve.csv`` (:mod:`~sb3_apple.experiments.lock` keeps two processes off one run);
- :mod:`~sb3_apple.experiments.paper`: the paper's published curves, by our env and method names.
"""
