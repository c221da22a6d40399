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

The same weights on both sides (their forward pass beside ours, value for value):

    # their agent's initial weights and its outputs on the episodes; without attention dropout, which their blocks
    # apply even in evaluation mode (the flag is not passed on to the attention), so the outputs are deterministic
    APPLE_REF_SRC=~/ref/apple_src python benchmarks/init_statistics.py theirs-weights /tmp/episodes.npz \\
        --out /tmp/their_weights.npz -- +experiments/dense/sac=sac wandb=false env_id=CircleSquare-v0 \\
        use_eval_env=false hydra.run.dir=/tmp/init_run algorithm.agent.transformer.attention_dropout_rate=0.0
    # those weights in our AppleSAC policy: the largest difference of every output
    python benchmarks/init_statistics.py same-weights /tmp/episodes.npz --weights /tmp/their_weights.npz

Their first critic step beside ours, on the same weights and batch, every dropout off (the reward, the target,
the gradients, one AdamW step):

    APPLE_REF_SRC=~/ref/apple_src python benchmarks/init_statistics.py theirs-first-update --out /tmp/first_update \\
        -- +experiments/dense/sac=sac wandb=false env_id=CircleSquare-v0 use_eval_env=false \\
        hydra.run.dir=/tmp/first_run algorithm.learning_starts=600 algorithm.env_steps=2000 seed=0
    python benchmarks/init_statistics.py same-first-update /tmp/first_update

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


def _with_their_agent(path: Path, overrides: list[str], use) -> None:
    """Builds the authors' agent through their main.py and calls ``use(agent, observations, previous, starts,
    step_no, actions)`` with the episodes in their input format instead of training (their code unchanged)."""
    source = os.path.join(os.environ["APPLE_REF_SRC"], "python")
    sys.path.insert(0, source)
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

    def build_and_use(self, vector_env):
        use(make_agent(self, vector_env), observations, previous, starts, step_no, jnp.asarray(data["actions"]))
        os._exit(0)  # their main would go on to train

    sac.SAC._mk_agent = build_and_use
    import runpy

    sys.argv = [os.path.join(source, "main.py"), *overrides]
    runpy.run_path(sys.argv[0], run_name="__main__")


def _their_outputs(agent, variables, observations, previous, starts, step_no, actions, seed: int) -> dict:
    """The agent's evaluation-mode outputs: states, prediction logits, the actor's loc and scale, its one-sample
    log-probability (summed over action dimensions) and both critics' Q on the stored actions."""
    import jax

    output, _ = agent.apply(variables, observations, previous, starts, step_no=step_no, evaluation_mode=True,
                            rngs=jax.random.PRNGKey(7))
    _, log_prob = output.action_distr.sample_and_log_prob(seed=jax.random.PRNGKey(100 + seed))
    q_values = agent.apply(variables, output.critic[:, :-1], actions, method=agent.estimate_value,
                           evaluation_mode=True, rngs=jax.random.PRNGKey(8))
    (distribution,) = jax.tree.leaves(output.action_distr.orig_tree, is_leaf=lambda leaf: hasattr(leaf, "loc"))
    return {"states": np.asarray(output.critic), "prediction": np.asarray(output.prediction),
            "loc": np.asarray(distribution.loc), "scale": np.asarray(distribution.scale),
            "log_prob": np.asarray(log_prob).sum(-1), "q": np.asarray(q_values)}


def _init(agent, observations, previous, seed: int):
    import jax
    import jax.numpy as jnp

    sample = {key: value[:4, :1] for key, value in observations.items()}
    return agent.init(jax.random.PRNGKey(seed), sample, previous[:4, :1], jnp.ones((4, 1), bool), evaluation_mode=True)


def theirs(path: Path, seeds: int, overrides: list[str]) -> None:
    labels = np.load(path)["labels"]

    def measure(agent, observations, previous, starts, step_no, actions):
        rows = []
        for seed in range(seeds):
            variables = _init(agent, observations, previous, seed)
            out = _their_outputs(agent, variables, observations, previous, starts, step_no, actions, seed)
            rows.append(statistics(out["states"], out["prediction"], labels, out["log_prob"], out["q"]))
        report(rows)

    _with_their_agent(path, overrides, measure)


def flatten_params(tree, prefix: str = "param") -> dict[str, np.ndarray]:
    """A Flax parameter tree as ``{"param/<module>/.../<name>": array}``."""
    flat: dict[str, np.ndarray] = {}
    for key, value in tree.items():
        path = f"{prefix}/{key}"
        flat.update(flatten_params(value, path) if hasattr(value, "items") else {path: np.asarray(value)})
    return flat


def their_weights(path: Path, out: Path, overrides: list[str]) -> None:
    """Writes the authors' initial weights (seed 0; ``param/<path>`` keys) and their outputs on the episodes."""

    def dump(agent, observations, previous, starts, step_no, actions):
        variables = _init(agent, observations, previous, 0)
        outputs = _their_outputs(agent, variables, observations, previous, starts, step_no, actions, 0)
        np.savez(out, **flatten_params(variables["params"]), **outputs)
        print(f"wrote {out}: their initial weights and outputs")

    _with_their_agent(path, overrides, dump)


def load_their_weights(policy, weights) -> None:
    """Copies the authors' SAC agent weights (``param/<path>`` arrays, as ``theirs-weights`` writes them) into our
    AppleSAC policy. Flax kernels are ``(in, out)`` (attention: ``(in, heads, head_dim)`` and ``(heads, head_dim,
    out)``), torch's ``(out, in)``; our fused ``qkv`` is their query, key and value, in that order, head-major."""
    import torch

    encoder = "param/sequence_encoders_actor/sequence_encoder/"

    def get(key: str) -> torch.Tensor:
        if key not in weights:
            raise ValueError(f"the authors' weights lack {key!r}: write them with 'theirs-weights' from their SAC agent")
        return torch.as_tensor(np.asarray(weights[key]))

    def dense(prefix: str, target: str, index: int | None = None) -> dict[str, torch.Tensor]:
        kernel, bias = get(prefix + "kernel"), get(prefix + "bias")
        if index is not None:
            kernel, bias = kernel[index], bias[index]
        return {target + "weight": kernel.reshape(-1, kernel.shape[-1]).T, target + "bias": bias.reshape(-1)}

    def norm(prefix: str, target: str) -> dict[str, torch.Tensor]:
        return {target + "weight": get(prefix + "LayerNorm_0/LayerNorm_0/scale"),
                target + "bias": get(prefix + "LayerNorm_0/LayerNorm_0/bias")}

    state = dense(encoder + "input_encoder/", "backbone.temporal.input_projection.")
    for block in range(len(policy.backbone.temporal.blocks)):
        attention = f"{encoder}transformer_encoder/layers_{2 * block}/"
        mlp = f"{encoder}transformer_encoder/layers_{2 * block + 1}/"
        heads = attention + "MultiHeadDotProductAttention_0/"
        ours = f"backbone.temporal.blocks.{block}."
        state.update(norm(attention, ours + "attention_norm."))
        state[ours + "qkv.weight"] = torch.cat([get(f"{heads}{name}/kernel").flatten(1).T
                                                for name in ("query", "key", "value")])
        state[ours + "qkv.bias"] = torch.cat([get(f"{heads}{name}/bias").flatten() for name in ("query", "key", "value")])
        state[ours + "attention_output.weight"] = get(heads + "out/kernel").flatten(0, 1).T
        state[ours + "attention_output.bias"] = get(heads + "out/bias")
        state.update(norm(mlp, ours + "mlp_norm."))
        state.update(dense(mlp + "hidden1/", ours + "mlp.0."))
        state.update(dense(mlp + "hidden2/", ours + "mlp.3."))
    # Their actor head: one DenseGeneral for the mean, one for the log-std; ours one layer, mean first.
    mean, log_std = (dense(f"param/actor_head/inner/DenseGeneral_{i}/", "") for i in (0, 1))
    state["actor_head.weight"] = torch.cat([mean["weight"], log_std["weight"]])
    state["actor_head.bias"] = torch.cat([mean["bias"], log_std["bias"]])
    state.update(dense("param/predictor_head/inner/", "prediction_head."))
    for critic in range(len(policy.critics)):
        ours = f"critics.{critic}."
        state.update(dense("param/q_function/backbone/intermediate_layer_0/", ours + "hidden1.", critic))
        state.update(dense("param/q_function/backbone/intermediate_layer_1/", ours + "hidden2.", critic))
        state.update(dense("param/q_function/VmapQFunctionCriticHead_0/DenseGeneral_0/", ours + "output.", critic))
    missing, unexpected = policy.load_state_dict(state, strict=False)
    missing = [name for name in missing if "_target" not in name]
    if missing or unexpected:
        raise ValueError(f"the authors' weights do not cover our policy: missing {missing}, unexpected {unexpected}")


def our_weights_in_flax_layout(policy) -> dict[str, np.ndarray]:
    """Our AppleSAC policy's weights written the way the authors' Flax agent holds them (the inverse of
    :func:`load_their_weights`): kernels (in, out), attention projections (in, heads, head_dim) and (heads, head_dim,
    out), the two critics stacked, the actor's mean and log-std as two layers."""
    weights, heads = {}, policy.backbone.temporal.num_heads
    state = {name: value.detach().numpy().copy() for name, value in policy.state_dict().items()}  # not views
    encoder = "param/sequence_encoders_actor/sequence_encoder/"
    weights[encoder + "input_encoder/kernel"] = state["backbone.temporal.input_projection.weight"].T
    weights[encoder + "input_encoder/bias"] = state["backbone.temporal.input_projection.bias"]
    for block in range(len(policy.backbone.temporal.blocks)):
        ours, width = f"backbone.temporal.blocks.{block}.", state["backbone.temporal.input_projection.bias"].shape[0]
        attention = f"{encoder}transformer_encoder/layers_{2 * block}/"
        mlp = f"{encoder}transformer_encoder/layers_{2 * block + 1}/"
        for prefix, norm in ((attention, "attention_norm"), (mlp, "mlp_norm")):
            weights[prefix + "LayerNorm_0/LayerNorm_0/scale"] = state[ours + norm + ".weight"]
            weights[prefix + "LayerNorm_0/LayerNorm_0/bias"] = state[ours + norm + ".bias"]
        for index, name in enumerate(("query", "key", "value")):
            rows = slice(index * width, (index + 1) * width)
            weights[f"{attention}MultiHeadDotProductAttention_0/{name}/kernel"] = (
                state[ours + "qkv.weight"][rows].T.reshape(width, heads, width // heads))
            weights[f"{attention}MultiHeadDotProductAttention_0/{name}/bias"] = (
                state[ours + "qkv.bias"][rows].reshape(heads, width // heads))
        weights[attention + "MultiHeadDotProductAttention_0/out/kernel"] = (
            state[ours + "attention_output.weight"].T.reshape(heads, width // heads, width))
        weights[attention + "MultiHeadDotProductAttention_0/out/bias"] = state[ours + "attention_output.bias"]
        for layer, index in (("hidden1", 0), ("hidden2", 3)):
            weights[f"{mlp}{layer}/kernel"] = state[f"{ours}mlp.{index}.weight"].T
            weights[f"{mlp}{layer}/bias"] = state[f"{ours}mlp.{index}.bias"]
    for index, rows in enumerate((slice(0, 2), slice(2, 4))):
        weights[f"param/actor_head/inner/DenseGeneral_{index}/kernel"] = state["actor_head.weight"][rows].T
        weights[f"param/actor_head/inner/DenseGeneral_{index}/bias"] = state["actor_head.bias"][rows]
    weights["param/predictor_head/inner/kernel"] = state["prediction_head.weight"].T
    weights["param/predictor_head/inner/bias"] = state["prediction_head.bias"]
    critics = range(len(policy.critics))
    for theirs, ours in (("backbone/intermediate_layer_0", "hidden1"), ("backbone/intermediate_layer_1", "hidden2"),
                         ("VmapQFunctionCriticHead_0/DenseGeneral_0", "output")):
        weights[f"param/q_function/{theirs}/kernel"] = np.stack([state[f"critics.{j}.{ours}.weight"].T for j in critics])
        weights[f"param/q_function/{theirs}/bias"] = np.stack([state[f"critics.{j}.{ours}.bias"] for j in critics])
    return weights


def same_weights(path: Path, weights_path: Path) -> dict[str, float]:
    """Our policy with the authors' weights on the same episodes (glimpses quantized as their buffer stores them):
    the largest absolute difference of each output, beside the RMS of theirs."""
    import torch

    from sb3_apple import AppleSAC
    from sb3_apple.common.policies import bound_log_std

    torch.set_num_threads(1)
    data, weights = np.load(path), np.load(weights_path)
    policy = AppleSAC("CircleSquare-v0", seed=0).policy
    load_their_weights(policy, weights)
    policy.set_training_mode(False)
    observations = {key: torch.as_tensor(data[key], dtype=torch.float32) for key in KEYS}
    observations["glimpse"] = torch.as_tensor(np.round(data["glimpse"] * 255) / 255, dtype=torch.float32)
    with torch.no_grad():
        states = policy.backbone(observations)
        mean, log_std = policy.actor_head(states).chunk(2, dim=-1)
        ours = {"states": states, "prediction": policy.prediction_head(states), "loc": mean,
                "scale": bound_log_std(log_std, policy.log_std_bound).exp(),
                "q": policy.q_values(flat_steps(states[:, :-1]), flat_steps(torch.as_tensor(data["actions"])))
                .reshape(len(policy.critics), *data["actions"].shape[:2])}
    differences = {}
    for name, value in ours.items():
        theirs_value = weights[name]
        differences[name] = float(np.abs(value.numpy() - theirs_value).max())
        print(json.dumps({"output": name, "max_abs_difference": differences[name],
                          "rms_theirs": float(np.sqrt(np.mean(np.square(theirs_value))))}))
    return differences


def their_first_update(out: Path, overrides: list[str]) -> None:
    """Runs the authors' SAC with every dropout off until its first critic step and writes what that step saw and
    did: the initial weights, the batch, the critic target, the gradients and the weights after the step.

    Their block and position dropouts are fixed at 0.1 in their code (Flax's ``nn.Dropout``, patched to the identity
    here; the attention's own is ``attention_dropout_rate=0.0``); the captures are host callbacks in their compiled
    step, the first of each kind being the first update's.
    """
    source = os.path.join(os.environ["APPLE_REF_SRC"], "python")
    sys.path.insert(0, source)
    import flax.linen
    import jax
    import trajectory_buffer  # the authors' modules
    from algorithm import sac
    from algorithm.modules.parameter_transformation import ParameterTransformation

    flax.linen.Dropout.__call__ = lambda self, inputs, deterministic=None, rng=None: inputs
    captured: dict[str, dict] = {}
    batch_size = [0]

    def keep(name: str, value: dict) -> None:
        captured.setdefault(name, value)
        if len(captured) == 5:
            out.mkdir(parents=True, exist_ok=True)
            for key, arrays in captured.items():
                np.savez(out / f"{key}.npz", **arrays)
            print(f"wrote {out}: {', '.join(captured)}")
            os._exit(0)  # their main would go on to train

    initial_state = sac.SAC._get_initial_algorithm_state

    def capture_initial_state_and_critic_step(self, initial_agent_state):
        batch_size[0] = self.config.batch_size
        jax.debug.callback(lambda params: keep("weights", flatten_params(params)), initial_agent_state["params"])
        state = initial_state(self, initial_agent_state)
        optimizer = self._SAC__critic_optimizer

        def update(gradients, optimizer_state, params):
            new_params, new_state = optimizer.update(gradients, optimizer_state, params)
            jax.debug.callback(lambda g, p: (keep("gradients", flatten_params(g)), keep("weights_after", flatten_params(p))),
                               gradients, new_params)
            return new_params, new_state

        self._SAC__critic_optimizer = ParameterTransformation(optimizer.init, update)
        return state

    sample_batch = trajectory_buffer.TrajectoryBuffer.sample_batch

    def capture_batch(self, *args, **kwargs):
        batch = sample_batch(self, *args, **kwargs)

        def write(batch):
            variables = batch.data.variables
            keep("batch", {**{key: np.asarray(value) for key, value in variables.obs.items()},
                           "action": np.asarray(variables.action), "terminated": np.asarray(variables.terminated),
                           "base_reward": np.asarray(variables.next_metadata.base_reward),
                           "label": np.asarray(variables.next_metadata.perception_target),
                           "valid": np.asarray(batch.data_valid)})

        jax.debug.callback(write, batch)
        return batch

    stop_gradient = jax.lax.stop_gradient

    def capture_target(x):
        # The critic's target is the one (batch, steps) array their critic loss stops the gradient of.
        if getattr(x, "ndim", 0) == 2 and x.shape[0] == batch_size[0]:
            jax.debug.callback(lambda target: keep("target", {"target": np.asarray(target)}), x)
        return stop_gradient(x)

    sac.SAC._get_initial_algorithm_state = capture_initial_state_and_critic_step
    trajectory_buffer.TrajectoryBuffer.sample_batch = capture_batch
    jax.lax.stop_gradient = capture_target
    import runpy

    sys.argv = [os.path.join(source, "main.py"), *overrides, "algorithm.agent.transformer.attention_dropout_rate=0.0",
                "algorithm.save_checkpoints=false"]
    runpy.run_path(sys.argv[0], run_name="__main__")


def same_first_update(folder: Path, draws: int = 20) -> dict[str, float]:
    """Our critic step on what the authors' first one saw (``theirs-first-update``), both without dropout: the
    recomputed reward and the target (ours over ``draws`` draws of the next actions, theirs one draw), our critic
    loss's gradients with their target beside theirs, and one step of our critic optimizer from their gradients
    beside their weights after the step. Prints and returns the largest relative differences."""
    import torch

    from sb3_apple import AppleSAC
    from sb3_apple.common.buffers import EpisodeBatch

    torch.set_num_threads(1)
    weights, batch_file, gradients, after = (dict(np.load(folder / f"{name}.npz"))
                                             for name in ("weights", "batch", "gradients", "weights_after"))
    their_target = torch.as_tensor(np.load(folder / "target.npz")["target"])

    def policy_with(arrays: dict[str, np.ndarray]):
        # Their critic step leaves the heads alone: their arrays hold none, ours keep the initial weights.
        policy = AppleSAC("CircleSquare-v0", seed=0).policy
        load_their_weights(policy, {**weights, **{"param" + key[len("grad"):] if key.startswith("grad") else key: value
                                                  for key, value in arrays.items()}})
        return policy

    model = AppleSAC("CircleSquare-v0", seed=0, schedule_horizon=250_000)
    policy = model.policy
    load_their_weights(policy, weights)
    policy.backbone_target.load_state_dict(policy.backbone.state_dict())
    policy.critics_target.load_state_dict(policy.critics.state_dict())
    policy.set_training_mode(False)
    observations = {"glimpse": torch.as_tensor(batch_file["glimpse"] / 255.0, dtype=torch.float32),
                    "glimpse_pos": torch.as_tensor(batch_file["glimpse_pos"]),
                    "time_step": torch.as_tensor(batch_file["time_step"])}
    steps = batch_file["action"].shape[1] - 1
    batch = EpisodeBatch(observations, torch.as_tensor(batch_file["action"][:, :-1]),
                         torch.as_tensor(batch_file["base_reward"][:, :-1]),
                         torch.as_tensor(batch_file["label"][:, :-1]).long(), torch.ones(len(their_target), steps),
                         torch.as_tensor(batch_file["terminated"][:, 1:]), torch.as_tensor(batch_file["valid"][:, 1:]))
    with torch.no_grad():
        states = policy.backbone(observations)
        rewards = model.loss_augmented_rewards(model._predictions(states[:, :-1], batch.actions), batch)
        target_states = flat_steps(policy.backbone_target(observations)[:, 1:])
        targets = []
        for draw in range(draws):
            torch.manual_seed(draw)
            next_actions, next_log_prob = policy.sample_action(states[:, 1:])
            next_q = policy.q_values(target_states, flat_steps(next_actions), target=True).min(0).values
            targets.append(rewards + model.gamma * (1 - batch.terminated.float())
                           * (next_q.reshape(rewards.shape) - next_log_prob))
    targets_ours = torch.stack(targets)
    last = (rewards[:, -1] - their_target[:, -1]).abs().max().item()  # the last step does not bootstrap
    print(json.dumps({"reward_last_step_max_abs_difference": last,
                      "target_mean_ours": targets_ours.mean().item(),
                      "target_mean_ours_std_over_draws": targets_ours.mean((1, 2)).std().item(),
                      "target_mean_theirs": their_target.mean().item()}))

    q_values = policy.q_values(flat_steps(policy.backbone(observations)[:, :-1]), flat_steps(batch.actions))
    sum(((q - their_target.reshape(-1)) ** 2).mean() for q in q_values).backward()
    their_gradients, their_after = dict(policy_with(gradients).named_parameters()), dict(policy_with(after).named_parameters())
    trained = [(name, p) for name, p in policy.named_parameters() if name.startswith(("backbone.", "critics."))]

    def relative(ours: torch.Tensor, theirs: torch.Tensor) -> float:
        return float((ours - theirs).norm() / theirs.norm().clamp_min(1e-20))

    gradient_difference = max(relative(p.grad, their_gradients[name].detach()) for name, p in trained)
    before = {name: p.detach().clone() for name, p in trained}
    for name, p in trained:
        p.grad = their_gradients[name].detach().clone()
    policy.critic_optimizer.step()
    step_difference = max(relative(p.detach() - before[name], their_after[name].detach() - before[name])
                          for name, p in trained)
    differences = {"gradients_max_relative_difference": gradient_difference,
                   "optimizer_step_max_relative_difference": step_difference}
    print(json.dumps(differences))
    return differences


def flat_steps(x):
    return x.reshape(-1, x.shape[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("mode", choices=["episodes", "ours", "theirs", "theirs-weights", "same-weights",
                                         "theirs-first-update", "same-first-update"])
    parser.add_argument("path", type=Path, nargs="?", help="the episodes file (ours, theirs)")
    parser.add_argument("--out", type=Path, help="where episodes (theirs-weights) writes the episodes (weights) file")
    parser.add_argument("--weights", type=Path, help="same-weights: the file theirs-weights wrote")
    parser.add_argument("--seeds", type=int, default=20, help="initialisation seeds 0..N-1")
    # theirs, theirs-weights: the authors' hydra overrides follow "--" (split off here: they start with "+")
    argv = sys.argv[1:]
    split = argv.index("--") if "--" in argv else len(argv)
    args, overrides = parser.parse_args(argv[:split]), argv[split + 1 :]
    if args.mode in ("theirs-first-update", "same-first-update"):
        if args.mode == "same-first-update":
            if args.path is None or not (args.path / "target.npz").is_file():
                parser.error(f"same-first-update needs the folder that theirs-first-update wrote, got {args.path}")
            same_first_update(args.path)
        elif "APPLE_REF_SRC" not in os.environ or args.out is None:
            parser.error("theirs-first-update needs APPLE_REF_SRC, the authors' checkout, and --out FOLDER")
        else:
            their_first_update(args.out, overrides)
    elif args.mode == "episodes":
        if args.out is None:
            parser.error("episodes needs --out FILE.npz")
        write_episodes(args.out)
    elif args.path is None or not args.path.is_file():
        parser.error(f"{args.mode} needs the episodes file that 'episodes --out' wrote, got {args.path}")
    elif args.mode == "ours":
        ours(args.path, args.seeds)
    elif args.mode == "same-weights":
        if args.weights is None or not args.weights.is_file():
            parser.error(f"same-weights needs --weights, the file that theirs-weights wrote, got {args.weights}")
        same_weights(args.path, args.weights)
    elif "APPLE_REF_SRC" not in os.environ:
        parser.error(f"{args.mode} needs APPLE_REF_SRC, the authors' checkout (shared/reference/jax_bench/README.md)")
    elif args.mode == "theirs":
        theirs(args.path, args.seeds, overrides)
    elif args.out is None:
        parser.error("theirs-weights needs --out FILE.npz")
    else:
        their_weights(args.path, args.out, overrides)


if __name__ == "__main__":
    main()
