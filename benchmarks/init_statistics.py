"""Untrained networks, ours beside the authors': the statistics of an APPLE-SAC agent at initialisation on the same
random-action CircleSquare-v0 episodes, over initialisation seeds.

    # 64 random-action episodes (17 observations each, actions uniform in [-1, 1]^2, with their labels)
    python benchmarks/init_statistics.py episodes --out /tmp/episodes.npz
    # our AppleSAC policy, 20 initialisations (--seeds)
    python benchmarks/init_statistics.py ours /tmp/episodes.npz
    # the authors' agent, built by their unchanged main.py (run with their venv, as shared/reference/jax_bench says);
    # the arguments after -- are their hydra overrides
    APPLE_REF_SRC=~/ref/apple_src python benchmarks/init_statistics.py theirs /tmp/episodes.npz -- \\
        +experiments/dense/sac=sac wandb=false env_id=CircleSquare-v0 use_eval_env=false hydra.run.dir=/tmp/init_run

Each initialisation prints one JSON line: the backbone states' RMS (all steps, the first, the last), the prediction
logits' RMS and their cross-entropy with the label (bits), the one-sample entropy ``-log pi`` of the actor's actions
(summed over action dimensions, as both codes do), and the mean and std of both critics' Q on the stored actions;
the last line is the mean +- std over the initialisations. Both networks are in evaluation mode (no dropout). The
authors' agent reads the glimpse as uint8, as their JaxWrapper stores it (``replay_buffer_img_dtype: u8``), so it is
given ``round(255 x)``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

KEYS = ("glimpse", "glimpse_pos", "time_step")


def statistics(states: np.ndarray, logits: np.ndarray, labels: np.ndarray, log_prob: np.ndarray,
               q_values: np.ndarray) -> dict[str, float]:
    """The printed statistics of one initialisation (``states`` and ``logits`` ``(B, T, .)``, ``log_prob`` ``(B, T)``
    summed over action dimensions, ``q_values`` any shape)."""
    shifted = logits - logits.max(-1, keepdims=True)
    log_softmax = shifted - np.log(np.exp(shifted).sum(-1, keepdims=True))
    cross_entropy = -np.take_along_axis(log_softmax, np.broadcast_to(labels[:, None, None], (*logits.shape[:2], 1)), -1)
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))  # noqa: E731
    return {"state_rms": rms(states), "state_rms_first": rms(states[:, 0]), "state_rms_last": rms(states[:, -1]),
            "logit_rms": rms(logits), "cross_entropy_bits": float(cross_entropy.mean() / math.log(2)),
            "entropy": float(-log_prob.mean()), "q_mean": float(q_values.mean()), "q_std": float(q_values.std())}


def report(rows: list[dict[str, float]]) -> None:
    for row in rows:
        print(json.dumps({key: round(value, 4) for key, value in row.items()}))
    print(json.dumps({key: f"{np.mean([r[key] for r in rows]):.2f} +- {np.std([r[key] for r in rows]):.2f}"
                      for key in rows[0]}))


def write_episodes(out: Path, episodes: int = 64) -> None:
    import gymnasium as gym

    import apple_envs  # noqa: F401  (registers the envs)

    env = gym.make_vec("apple_envs/CircleSquare-v0", num_envs=episodes, vectorization_mode="sync")
    observation, info = env.reset(seed=123)
    rng = np.random.default_rng(0)
    observations, actions = {key: [observation[key]] for key in KEYS}, []
    labels = None
    for _ in range(16):
        action = rng.uniform(-1, 1, size=(episodes, 2)).astype(np.float32)
        actions.append(action)
        observation, _, _, _, info = env.step({"action": action, "prediction": np.zeros((episodes, 2), np.float32)})
        labels = info["prediction"]["target"] if labels is None else labels
        for key in KEYS:
            observations[key].append(observation[key])
    np.savez(out, actions=np.stack(actions, 1), labels=np.asarray(labels),
             **{key: np.stack(values, 1) for key, values in observations.items()})
    print(f"wrote {out}: {episodes} episodes of 17 observations")


def ours(path: Path, seeds: int) -> None:
    import torch

    from sb3_apple import AppleSAC

    torch.set_num_threads(1)
    data = np.load(path)
    observations = {key: torch.as_tensor(data[key]) for key in KEYS}
    rows = []
    for seed in range(seeds):
        policy = AppleSAC("CircleSquare-v0", seed=seed).policy
        policy.set_training_mode(False)
        torch.manual_seed(100 + seed)
        with torch.no_grad():
            states = policy.backbone(observations)
            _, log_prob = policy.sample_action(states)
            q_values = policy.q_values(states[:, :-1].reshape(-1, states.shape[-1]),
                                       torch.as_tensor(data["actions"]).reshape(-1, 2))
            rows.append(statistics(states.numpy(), policy.prediction_head(states).numpy(), data["labels"],
                                   log_prob.numpy(), q_values.numpy()))
    report(rows)


def theirs(path: Path, seeds: int, overrides: list[str]) -> None:
    """Builds the authors' agent through their main.py and measures it instead of training (their code unchanged)."""
    source = os.path.join(os.environ["APPLE_REF_SRC"], "python")
    sys.path.insert(0, source)
    import jax
    import jax.numpy as jnp
    from algorithm import sac  # the authors' module

    data = np.load(path)
    observations = {"glimpse": jnp.asarray(np.round(data["glimpse"] * 255).astype(np.uint8)),
                    "glimpse_pos": jnp.asarray(data["glimpse_pos"]), "time_step": jnp.asarray(data["time_step"])}
    batch, steps = data["time_step"].shape
    previous = jnp.zeros((batch, steps, 2))
    starts = jnp.zeros((batch, steps), bool).at[:, 0].set(True)
    step_no = jnp.broadcast_to(jnp.arange(steps), (batch, steps))
    make_agent = sac.SAC._mk_agent

    def measure(self, vector_env):
        agent = make_agent(self, vector_env)
        rows = []
        for seed in range(seeds):
            sample = {key: value[:4, :1] for key, value in observations.items()}
            variables = agent.init(jax.random.PRNGKey(seed), sample, previous[:4, :1], jnp.ones((4, 1), bool),
                                   evaluation_mode=True)
            output, _ = agent.apply(variables, observations, previous, starts, step_no=step_no, evaluation_mode=True,
                                    rngs=jax.random.PRNGKey(7))
            _, log_prob = output.action_distr.sample_and_log_prob(seed=jax.random.PRNGKey(100 + seed))
            q_values = agent.apply(variables, output.critic[:, :-1], jnp.asarray(data["actions"]),
                                   method=agent.estimate_value, evaluation_mode=True, rngs=jax.random.PRNGKey(8))
            rows.append(statistics(np.asarray(output.critic), np.asarray(output.prediction), data["labels"],
                                   np.asarray(log_prob).sum(-1), np.asarray(q_values)))
        report(rows)
        os._exit(0)  # their main would go on to train

    sac.SAC._mk_agent = measure
    import runpy

    sys.argv = [os.path.join(source, "main.py"), *overrides]
    runpy.run_path(sys.argv[0], run_name="__main__")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("mode", choices=["episodes", "ours", "theirs"])
    parser.add_argument("path", type=Path, nargs="?", help="the episodes file (ours, theirs)")
    parser.add_argument("--out", type=Path, help="where episodes writes the episodes file")
    parser.add_argument("--seeds", type=int, default=20, help="initialisation seeds 0..N-1")
    parser.add_argument("overrides", nargs="*", help="theirs: the authors' hydra overrides (after --)")
    args = parser.parse_args()
    if args.mode == "episodes":
        if args.out is None:
            parser.error("episodes needs --out FILE.npz")
        write_episodes(args.out)
    elif args.path is None or not args.path.is_file():
        parser.error(f"{args.mode} needs the episodes file that 'episodes --out' wrote, got {args.path}")
    elif args.mode == "ours":
        ours(args.path, args.seeds)
    else:
        if "APPLE_REF_SRC" not in os.environ:
            parser.error("theirs needs APPLE_REF_SRC, the authors' checkout (shared/reference/jax_bench/README.md)")
        theirs(args.path, args.seeds, args.overrides)


if __name__ == "__main__":
    main()
