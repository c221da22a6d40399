"""Gradient updates per second and env steps per second of AppleCrossQ and AppleSAC.

    python benchmarks/update_throughput.py                 # CPU, and CUDA when available
    python benchmarks/update_throughput.py --threads 2 --devices cpu
    python benchmarks/update_throughput.py --baseline 74e3cc5 --inputs tactile --devices cpu   # side by side

``--baseline REF`` checks the git ref out into a temporary worktree and times it beside the current tree, each
measurement in a fresh process (the package imported from that tree through ``PYTHONPATH``), alternating
baseline, current, baseline, current, and prints both and their ratio: a speed-up measured in one run on one machine.

"updates/s" counts critic updates (one per unit of UTD), each followed on average by one actor/prediction/
temperature step (two after every second critic update), as the authors' code counts them. Inputs:

- glimpse: CircleSquare-v0 (5x5 glimpse, no vision encoder), batch = the preset's episodes x 17 steps;
- tactile: TactileMNIST-v0 (a 32x32x3 uint8 GelSight image + the sensor position per step, 10 classes), so the ViT
  encoder runs.

"env steps/s" is a full learn() loop at the preset's final UTD (CrossQ 3.5, SAC 4.0/1.5), env stepping included.
"GFLOP/update" is counted by ``torch.utils.flop_counter.FlopCounterMode`` over one policy-delay cycle (critic updates
with and without their actor round); "GFLOP/s" is that times updates/s, printed beside the rate this machine reaches
on a 1024^3 fp32 matrix product with the same threads, so that the distance to the limit shows.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch
from torch.utils.flop_counter import FlopCounterMode

import apple_envs  # noqa: F401  (registers the ids)

# Only what every timed version of the package has: a --baseline worker imports an older tree.
from sb3_apple import AppleCrossQ, AppleSAC

TIMED_METHODS = {"crossq": AppleCrossQ, "sac": AppleSAC}


def help_formatter() -> type[argparse.HelpFormatter]:
    try:
        from sb3_apple.cli.common import HelpFormatter
    except ImportError:  # a --baseline worker in a tree older than sb3_apple.experiments
        return argparse.HelpFormatter
    return HelpFormatter


def make_env(kind: str) -> str:
    return "CircleSquare-v0" if kind == "glimpse" else "TactileMNIST-v0"


def updates_per_second(algorithm: type, kind: str, device: str, seconds: float) -> tuple[float, int, float, float]:
    model = algorithm(make_env(kind), learning_starts=160, device=device, seed=0, buffer_size=20_000)
    model.torch_threads = torch.get_num_threads()  # learn() would set its default (an older tree ignores it)
    model.learn(256)
    batch = model.replay_buffer.sample(model.batch_size)
    model.policy.set_training_mode(True)
    for _ in range(10):  # warm-up (allocator, kernels)
        model._update(batch)
    if device == "cuda":
        torch.cuda.synchronize()
    count, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(10):
            model._update(batch)
        count += 10
        if device == "cuda":
            torch.cuda.synchronize()
    rate = count / (time.perf_counter() - start)
    gflop = gflop_per_update(model, batch)
    model._train_stats = {}
    return rate, model.batch_size, model.replay_buffer.bytes_per_transition(), gflop


def gflop_per_update(model: Any, batch: Any) -> float:
    """Floating-point operations of an update, averaged over one policy-delay cycle (``FlopCounterMode``)."""
    totals = []
    for _ in range(model.preset.policy_delay):
        with FlopCounterMode(display=False) as counter:
            model._update(batch)
        totals.append(counter.get_total_flops())
    return sum(totals) / len(totals) / 1e9


def matmul_gflops(device: str, size: int = 1024, seconds: float = 1.0) -> float:
    """fp32 GFLOP/s of ``size``^3 matrix products on ``device`` (the machine's own ceiling for dense kernels)."""
    a, b = (torch.randn(size, size, device=device) for _ in range(2))
    for _ in range(3):
        a @ b
    count, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        a @ b
        count += 1
    if device == "cuda":
        torch.cuda.synchronize()
    return 2 * size**3 * count / (time.perf_counter() - start) / 1e9


def env_steps_per_second(algorithm: type, kind: str, device: str, steps: int) -> tuple[float, float]:
    probe = algorithm(make_env(kind), device=device)
    final_utd = probe.preset.final_utd
    model = algorithm(
        make_env(kind), learning_starts=160, initial_utd=final_utd, device=device, seed=0, buffer_size=20_000
    )
    model.torch_threads = torch.get_num_threads()
    model.learn(160)  # fill the buffer past learning_starts
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start), final_utd


REPOSITORY = Path(__file__).resolve().parents[1]


def measure_in_tree(tree: Path, args: argparse.Namespace, name: str, kind: str, device: str) -> dict:
    """One measurement in a new process that imports sb3_apple and apple_envs from ``tree``."""
    command = [sys.executable, __file__, "--worker", "--devices", device, "--methods", name, "--inputs", kind,
               "--threads", str(args.threads), "--seconds", str(args.seconds), "--env-steps", str(args.env_steps)]
    environment = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": str(args.threads)}
    result = subprocess.run(command, env=environment, cwd=tree, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"the measurement in {tree} failed:\n{result.stderr[-3000:]}")
    return json.loads(result.stdout.strip().splitlines()[-1])


def compare_with_baseline(args: argparse.Namespace) -> None:
    with tempfile.TemporaryDirectory() as folder:
        baseline = Path(folder) / "baseline"
        subprocess.run(["git", "-C", str(REPOSITORY), "worktree", "add", "--detach", str(baseline), args.baseline],
                       check=True, capture_output=True)
        try:
            print(f"baseline {args.baseline} against the current tree, {args.threads} CPU threads, {args.repeats} "
                  f"alternating repeats")
            print(f"{'algorithm':<10} {'input':<8} {'device':<6} {'baseline updates/s':>19} {'current updates/s':>18} "
                  f"{'ratio':>6}")
            for device in args.devices:
                for name in args.methods:
                    for kind in args.inputs:
                        rates: dict[str, list[float]] = {"baseline": [], "current": []}
                        for _ in range(args.repeats):
                            for label, tree in (("baseline", baseline), ("current", REPOSITORY)):
                                result = measure_in_tree(tree, args, name, kind, device)
                                if not Path(result["package"]).resolve().is_relative_to(tree.resolve()):
                                    raise RuntimeError(f"{label} imported sb3_apple from {result['package']}")
                                rates[label].append(result["updates_per_s"])
                        old, new = max(rates["baseline"]), max(rates["current"])
                        print(f"{name:<10} {kind:<8} {device:<6} {old:>19.1f} {new:>18.1f} {new / old:>5.2f}x "
                              f"(all: {rates})", flush=True)
        finally:
            subprocess.run(["git", "-C", str(REPOSITORY), "worktree", "remove", "--force", str(baseline)], check=False)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=help_formatter())
    parser.add_argument("--devices", nargs="+", default=["cpu", "cuda"] if torch.cuda.is_available() else ["cpu"],
                        help="devices to time")
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    parser.add_argument("--seconds", type=float, default=10.0, help="measuring time per update benchmark")
    parser.add_argument("--env-steps", type=int, default=400, help="env steps of the learn() benchmark")
    parser.add_argument("--methods", nargs="+", default=list(TIMED_METHODS), choices=list(TIMED_METHODS), help="which to time")
    parser.add_argument("--inputs", nargs="+", default=["glimpse", "tactile"], choices=["glimpse", "tactile"],
                        help="CircleSquare glimpses or TactileMNIST images (ViT)")
    parser.add_argument("--baseline", default=None, help="a git ref to time side by side with the current tree")
    parser.add_argument("--repeats", type=int, default=2, help="alternating measurements per side (--baseline)")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.baseline is not None:
        compare_with_baseline(args)
        return
    if args.worker:  # one update measurement, as JSON, for compare_with_baseline
        rate, _, _, _ = updates_per_second(TIMED_METHODS[args.methods[0]], args.inputs[0], args.devices[0], args.seconds)
        import sb3_apple

        print(json.dumps({"updates_per_s": rate, "package": sb3_apple.__file__}))
        return
    print(f"torch {torch.__version__}, {args.threads} CPU threads")
    for device in args.devices:
        print(f"{device}: 1024^3 fp32 matrix products at {matmul_gflops(device):.0f} GFLOP/s")
    print(f"{'algorithm':<10} {'input':<8} {'device':<6} {'batch':>9} {'updates/s':>10} {'env steps/s':>12} "
          f"{'(UTD)':>6} {'GFLOP/update':>13} {'GFLOP/s':>8} {'B/transition':>13}")
    for device in args.devices:
        for name in args.methods:
            for kind in args.inputs:
                algorithm = TIMED_METHODS[name]
                rate, batch_size, bytes_per_transition, gflop = updates_per_second(algorithm, kind, device, args.seconds)
                env_rate, utd = env_steps_per_second(algorithm, kind, device, args.env_steps)
                print(f"{name:<10} {kind:<8} {device:<6} {f'{batch_size}x17':>9} {rate:>10.1f} {env_rate:>12.1f} "
                      f"{utd:>6.2f} {gflop:>13.2f} {gflop * rate:>8.1f} {bytes_per_transition:>13.0f}", flush=True)


if __name__ == "__main__":
    main()
