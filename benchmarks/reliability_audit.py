"""The reliability audit: what users and accidents do to a run, counted (docs/notes/2026-12-16_reliability_audit.md).

    python benchmarks/reliability_audit.py --steps-per-id 4000 --kills 9 --out /tmp/audit

1. Env fuzzing: every registered id (CIFAR-10 needs its files) steps through random actions, three times out of
   range, checking that observations stay inside their space and rewards and metrics are finite, and takes every
   malformed action of :mod:`apple_envs.fuzz`, each of which must raise a ``ValueError`` with its message (anything
   else, or no error, counts as unclear) and leave the env able to step.
2. ``predict()`` fuzzing: a model of every id gets malformed observations (not a dict, a key missing or extra, each
   key in a wrong shape, extra batch dimensions, batches that disagree); each must raise a ``ValueError``.
3. Kills: ``sb3-apple train`` on CircleSquare-v0 is killed with SIGKILL at random moments and restarted
   until it finishes; after each kill its checkpoint must load as one unit (model, buffer and manifest of one step).
   The final curve and weights must equal those of the same run never killed.
4. Crafted and damaged files: a model file with a code-running payload in each pickled field, a pickled buffer with
   one, and model and buffer files with one flipped byte at random places; nothing may run, and no damaged file may
   load.
5. Same-seed runs: two runs of one seed must be bit-identical.

Prints a markdown table (and writes it to ``<out>/audit.md``); it takes about 10 minutes on two cores.
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import json
import os
import pickle
import re
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import cloudpickle
import gymnasium as gym
import numpy as np
import torch

import apple_envs
from apple_envs.fuzz import malformed_actions
from sb3_apple import AppleCrossQ
from sb3_apple.common.callbacks import load_checkpoint
from sb3_apple.cli.common import HelpFormatter

REPOSITORY = Path(__file__).resolve().parents[1]
SLOW_STEP_SECONDS = 10.0  # a step slower than this counts as a hang


def fuzz_envs(env_ids: list[str], steps_per_id: int) -> dict[str, int]:
    counts = dict(ids=len(env_ids), random_steps=0, malformed=0, clear=0, unclear=0, leaks=0, hangs=0, broken_after=0)
    for env_id in env_ids:
        env = gym.make_vec(env_id, num_envs=2)
        env.action_space.seed(0)
        env.reset(seed=0)
        for step in range(steps_per_id // 2):
            action = env.action_space.sample()
            if step % 3 == 0:
                action["action"] = action["action"] * 3.0  # out of range: clipped, never an error
            start = time.perf_counter()
            observation, reward, _, _, info = env.step(action)
            counts["hangs"] += time.perf_counter() - start > SLOW_STEP_SECONDS
            finite = np.all(np.isfinite(reward)) and all(
                np.all(np.isfinite(v)) for v in info["prediction"]["metrics"].values())
            counts["leaks"] += not (finite and env.observation_space.contains(observation))
            counts["random_steps"] += 2
        for action, message in malformed_actions(env):
            counts["malformed"] += 1
            try:
                env.step(action)
            except ValueError as error:
                counts["clear" if re.search(message, str(error)) else "unclear"] += 1
            except Exception:  # counted: it is what the audit looks for
                counts["unclear"] += 1
            else:
                counts["unclear"] += 1
            try:
                env.step(env.action_space.sample())
            except Exception:
                counts["broken_after"] += 1
        env.close()
    return counts


def malformed_observations(space: gym.spaces.Dict) -> list[object]:
    valid = {key: np.asarray(value) for key, value in space.sample().items()}
    batch = {key: np.stack([value, value]) for key, value in valid.items()}
    cases: list[object] = [np.zeros(3), None, "observation", list(valid.values()), {**valid, "extra": np.zeros(1)},
                           {key: value[None, None] for key, value in valid.items()},
                           {**batch, next(iter(valid)): valid[next(iter(valid))]} if len(valid) > 1 else None]
    for key, value in valid.items():
        cases.append({k: v for k, v in valid.items() if k != key})
        cases.append({**valid, key: np.zeros((*value.shape, 2), value.dtype)})
        cases.append({**valid, key: np.zeros((*value.shape[:-1], value.shape[-1] + 1) if value.ndim else (2, 2))})
    return [case for case in cases if case is not None]


def fuzz_predict(env_ids: list[str]) -> dict[str, int]:
    counts = dict(ids=len(env_ids), malformed=0, clear=0, unclear=0)
    for env_id in env_ids:
        model = AppleCrossQ(env_id, n_envs=1, seed=0)
        for observation in malformed_observations(model.observation_space):
            counts["malformed"] += 1
            try:
                model.predict(observation)
            except ValueError:
                counts["clear"] += 1
            except Exception:
                counts["unclear"] += 1
            else:
                counts["unclear"] += 1
        model.env.close()
    return counts


def train_command(out: Path, steps: int) -> list[str]:
    return [sys.executable, "-m", "sb3_apple", "train", "--method", "crossq", "--env",
            "CircleSquare-v0", "--steps", str(steps), "--seed", "0", "--out", str(out), "--eval-every", "400",
            "--eval-episodes", "20", "--checkpoint-every", "300", "--override", "learning_starts=400", "final_utd=1.0"]


def checkpoint_is_one_unit(out: Path) -> tuple[bool, int]:
    """Whether the run's checkpoint loads as one unit, and its step (0 when there is none yet)."""
    manifest = out / "checkpoint.json"
    if not manifest.exists():
        return not list(out.glob("checkpoint-*.zip")), 0  # no manifest: no pair may be half-announced
    model = load_checkpoint(AppleCrossQ, out / "checkpoint")
    stored = model.replay_buffer.size()
    step = json.loads(manifest.read_text())["step"]
    return model.num_timesteps == step and stored <= step, step


def kill_and_resume(out: Path, steps: int, kills: int, seed: int) -> dict[str, object]:
    environment = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPOSITORY)}
    whole, killed = out / "whole", out / "killed"
    start = time.perf_counter()
    subprocess.run(train_command(whole, steps), env=environment, check=True, capture_output=True)
    run_seconds = time.perf_counter() - start
    rng = np.random.default_rng(seed)
    survived, consistent, resumed_from = 0, 0, []
    while not (killed / "done").exists():
        log = (out / f"killed_{survived}.log").open("w")
        process = subprocess.Popen(train_command(killed, steps), env=environment, stdout=log, stderr=log)
        if survived < kills:
            try:
                process.wait(timeout=float(rng.uniform(0.1, 0.4)) * run_seconds)
            except subprocess.TimeoutExpired:
                process.send_signal(signal.SIGKILL)
                process.wait()
                survived += 1
                ok, step = checkpoint_is_one_unit(killed)
                consistent += ok
                resumed_from.append(step)
                continue
        if process.wait() != 0:
            raise RuntimeError(f"the restarted run failed (see {log.name}): {' '.join(train_command(killed, steps))}")
    same_curve = (whole / "curve.csv").read_text() == (killed / "curve.csv").read_text()
    first, second = (load_checkpoint(AppleCrossQ, run / "checkpoint") for run in (whole, killed))
    same_weights = all(torch.equal(a, b) for a, b in zip(first.policy.state_dict().values(),
                                                         second.policy.state_dict().values(), strict=True))
    return dict(kills=survived, consistent=consistent, resumed_from=resumed_from, same_curve=same_curve,
                same_weights=same_weights, run_seconds=round(run_seconds))


def _serialized_fields(path: Path) -> dict[str, dict]:
    with zipfile.ZipFile(path) as archive:
        data = json.loads(archive.read("data"))
    return {key: value for key, value in data.items() if isinstance(value, dict) and ":serialized:" in value}


def _rewrite_zip(source: Path, target: Path, data_update: dict) -> None:
    with zipfile.ZipFile(source) as original, zipfile.ZipFile(target, "w") as crafted:
        for name in original.namelist():
            content = original.read(name)
            if name == "data":
                content = json.dumps({**json.loads(content), **data_update}).encode()
            crafted.writestr(name, content)


class _Payload:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (self.marker.write_text, ("code ran",))


def crafted_and_damaged_files(out: Path, flips: int, seed: int) -> dict[str, int]:
    out.mkdir(parents=True, exist_ok=True)
    marker = out / "code_ran"
    model = AppleCrossQ("CircleSquare-v0", learning_starts=64, batch_size=4, n_envs=2, seed=0)
    model.learn(128)
    model.save(out / "good")
    buffer_path = model.save_replay_buffer(out / "good_buffer")
    counts = dict(crafted=0, code_ran=0, damaged=0, damaged_loaded=0, harmless=0, unclear=0)
    payload = {":serialized:": base64.b64encode(cloudpickle.dumps(_Payload(marker))).decode()}
    for field in _serialized_fields(out / "good.zip"):
        _rewrite_zip(out / "good.zip", out / "crafted.zip", {field: payload})
        counts["crafted"] += 1
        with contextlib.suppress(ValueError):  # refused: what should happen
            AppleCrossQ.load(out / "crafted.zip")
        counts["code_ran"] += marker.exists()
        marker.unlink(missing_ok=True)
    (out / "crafted_buffer.pkl").write_bytes(pickle.dumps(_Payload(marker)))
    counts["crafted"] += 1
    with contextlib.suppress(ValueError):
        model.load_replay_buffer(out / "crafted_buffer.pkl")
    counts["code_ran"] += marker.exists()
    rng = np.random.default_rng(seed)
    weights = {name: tensor.clone() for name, tensor in model.policy.state_dict().items()}
    storage = {name: tensor.clone() for name, tensor in model.replay_buffer._storage().items()}

    def model_unchanged(path: Path) -> bool:
        loaded = AppleCrossQ.load(path)
        return loaded.num_timesteps == model.num_timesteps and all(
            torch.equal(tensor, weights[name]) for name, tensor in loaded.policy.state_dict().items())

    def buffer_unchanged(path: Path) -> bool:
        model.load_replay_buffer(path)
        return all(torch.equal(tensor, storage[name][: len(tensor)])
                   for name, tensor in model.replay_buffer._storage().items())

    for original, unchanged in ((out / "good.zip", model_unchanged), (buffer_path, buffer_unchanged)):
        content = original.read_bytes()
        for _ in range(flips):
            damaged = bytearray(content)
            damaged[int(rng.integers(len(damaged)))] ^= 1 << int(rng.integers(8))
            path = original.with_name("damaged" + original.suffix)
            path.write_bytes(bytes(damaged))
            counts["damaged"] += 1
            try:
                same = unchanged(path)
            except ValueError:
                continue
            except Exception:
                counts["unclear"] += 1
                continue
            # A bit in a part that nothing reads (a timestamp, system_info.txt) changes nothing that loads.
            counts["harmless" if same else "damaged_loaded"] += 1
    return counts


def same_seed_runs_agree() -> bool:
    runs = []
    for _ in range(2):
        model = AppleCrossQ("CircleSquare-v0", learning_starts=64, batch_size=4, n_envs=2, seed=3)
        model.learn(256)
        runs.append([p.detach().clone() for p in model.policy.parameters()])
    return all(torch.equal(a, b) for a, b in zip(*runs, strict=True))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--steps-per-id", type=int, default=4000, help="random env steps per id (2 sub-envs)")
    parser.add_argument("--kills", type=int, default=9, help="kills of the training run, at most")
    parser.add_argument("--train-steps", type=int, default=2000, help="length of the killed training run")
    parser.add_argument("--flips", type=int, default=30, help="damaged copies of each file")
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill times and bit flips")
    parser.add_argument("--out", type=Path, required=True, help="scratch folder (outside the repository)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    env_ids = [env_id for env_id in apple_envs.all_env_ids() if not env_id.startswith("CIFAR10")]
    start = time.perf_counter()
    envs = fuzz_envs(env_ids, args.steps_per_id)
    print("envs", envs, flush=True)
    predict = fuzz_predict(env_ids)
    print("predict", predict, flush=True)
    kills = kill_and_resume(args.out / "kills", args.train_steps, args.kills, args.seed)
    print("kills", kills, flush=True)
    files = crafted_and_damaged_files(args.out / "files", args.flips, args.seed)
    print("files", files, flush=True)
    deterministic = same_seed_runs_agree()
    rows = [
        ("env fuzzing", f"{envs['ids']} ids, {envs['random_steps']:,} random steps, {envs['malformed']:,} malformed "
         "actions", f"{envs['clear']:,} clear errors, {envs['unclear']} unclear, {envs['leaks']} NaN/space leaks, "
         f"{envs['hangs']} hangs, {envs['broken_after']} envs broken after an error"),
        ("predict() fuzzing", f"{predict['ids']} ids, {predict['malformed']:,} malformed observations",
         f"{predict['clear']:,} clear errors, {predict['unclear']} unclear"),
        ("kill -9 during training", f"{kills['kills']} kills of a {args.train_steps}-step CircleSquare CrossQ run "
         f"({kills['run_seconds']} s uninterrupted), resumed from steps {kills['resumed_from']}",
         f"{kills['consistent']}/{kills['kills']} checkpoints one unit after the kill; final curve identical to the "
         f"uninterrupted run: {kills['same_curve']}; weights identical: {kills['same_weights']}"),
        ("crafted files", f"{files['crafted']} (a payload in each pickled model field, a pickled buffer)",
         f"{files['code_ran']} ran code"),
        ("damaged files", f"{files['damaged']} (one flipped bit in a model zip or a buffer .npz)",
         f"{files['damaged_loaded']} loaded with changed content, {files['unclear']} unclear errors, "
         f"{files['harmless']} loaded unchanged (the bit was in metadata that nothing reads)"),
        ("same-seed runs", "2 CrossQ runs of seed 3, 256 steps", f"bit-identical: {deterministic}"),
    ]
    table = "| audit | inputs | outcome |\n|---|---|---|\n" + "\n".join(f"| {a} | {b} | {c} |" for a, b, c in rows)
    table += f"\n\n({time.perf_counter() - start:.0f} s)\n"
    (args.out / "audit.md").write_text(table)
    print(table)


if __name__ == "__main__":
    main()
