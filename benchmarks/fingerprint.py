"""A seeded short training run's fingerprint: every logged value and a hash of the final weights, to show that a
refactoring changed no number.

    python benchmarks/fingerprint.py --out /tmp/before          # on the old code
    python benchmarks/fingerprint.py --out /tmp/after --compare /tmp/before

The run: AppleCrossQ on CircleSquare-v0, seed 0, 3,000 env steps on the 250K schedule with updates from step 1,000,
one torch thread. Timings (``time/*`` rates) are left out of the comparison; everything else must be bit-identical.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import sys
from pathlib import Path

from sb3_apple.cli.common import HelpFormatter

TIMING_COLUMNS = ("time/fps", "time/time_elapsed", "time/updates_per_s")


def fingerprint(out: Path, steps: int) -> str:
    """Train the run, log every value to ``out/progress.csv`` and return the SHA-256 of the final weights."""
    import torch
    from stable_baselines3.common.logger import configure

    from sb3_apple import AppleCrossQ

    torch.set_num_threads(1)
    model = AppleCrossQ("CircleSquare-v0", seed=0, learning_starts=1000, schedule_horizon=250_000)
    model.set_logger(configure(str(out), ["csv"]))
    model.learn(steps, log_interval=1)
    digest = hashlib.sha256()
    for name, tensor in sorted(model.policy.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().numpy().tobytes())
    (out / "weights.sha256").write_text(digest.hexdigest() + "\n")
    return digest.hexdigest()


def logged_values(out: Path) -> list[dict[str, str]]:
    with (out / "progress.csv").open() as file:
        return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in csv.DictReader(file)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="folder for progress.csv and weights.sha256")
    parser.add_argument("--steps", type=int, default=3000, help="env steps of the run")
    parser.add_argument("--compare", type=Path, help="a folder written before, to compare with")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"weights sha256 {fingerprint(args.out, args.steps)}")
    if args.compare is None:
        return
    ours, theirs = logged_values(args.out), logged_values(args.compare)
    differing = [(i, key) for i, (a, b) in enumerate(zip(ours, theirs, strict=False)) for key in a.keys() | b.keys()
                 if a.get(key) != b.get(key)]
    same_weights = (args.out / "weights.sha256").read_text() == (args.compare / "weights.sha256").read_text()
    print(f"{len(ours)} and {len(theirs)} logged rows, {len(differing)} differing values "
          f"(first: {differing[:3]}), weights {'identical' if same_weights else 'DIFFERENT'}")
    if differing or len(ours) != len(theirs) or not same_weights:
        sys.exit(1)


if __name__ == "__main__":
    main()
