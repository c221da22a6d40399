"""Constructor arguments that AppleSAC and AppleCrossQ share (their docstrings refer here)."""

APPLE_PARAMETERS_DOC = """
    :param env: An env id (built with ``gym.make_vec``), a gymnasium env or a gymnasium vector env that follows the
        active-perception protocol (ours or ap_gym's). A plain env raises ``TypeError``.
    :param n_envs: Parallel envs when ``env`` is an id (default: the preset's 4).
    :param env_kwargs: Keyword arguments for ``gym.make_vec``.
    :param schedule_horizon: Env steps over which the UTD and learning-rate schedules run; default: the
        ``total_timesteps`` of the first ``learn`` call, so that a run stopped early or resumed keeps its schedule.
    :param backbone: The temporal model: ``"transformer"`` (the paper's causal transformer) or ``"lstm"`` (the LSTM
        ablation, ``*_lstm`` in the paper's data); the per-step encoder is the same.
    :param pure_rl: PURE-RL (``*_pure_rl`` in the paper's data): the prediction becomes part of the RL action
        (squashed to [-1, 1], times 10), learned from the loss in the reward only; no supervised prediction loss.
    :param buffer_size: Replay capacity in transitions; default: the whole run, capped with a vision encoder at the
        preset's ``vision_buffer_size_per_env`` (1.25M, the authors') times ``n_envs``.
    :param count_reset_steps: Count the env step that each automatic reset spends, as ap_gym and the authors'
        code do (T + 1 steps per T-step episode, for the x-axis, ``learning_starts`` and the schedules); False
        counts transitions (docs/fidelity.md, row 9).
    :param transformer_kwargs: Overrides of the causal transformer (``model_dim``, ``num_layers``, ...).
    :param vit_kwargs: Overrides of the ViT encoder (``patch_size``, ``width``, ...).
    :param policy_kwargs: Overrides of the policy's constructor arguments.
    :param tensorboard_log: TensorBoard log folder.
    :param verbose: 0 silent, 1 SB3's progress tables.
    :param seed: Random seed.
    :param device: ``"auto"``, ``"cpu"`` or ``"cuda"``.
    :param torch_threads: torch's intra-op threads while this model learns on the CPU (``torch.set_num_threads``,
        set at each ``learn`` call; process-wide). Default 1: APPLE's kernels are too small to gain from more
        (at most 1.2x with 2 threads on an idle 2-core box) and lose 7-12x when the cores are shared
        (benchmarks/RESULTS.md). ``None`` leaves torch's setting alone. Ignored on other devices.
    :param preset_overrides: Any field of :class:`sb3_apple.common.presets.ApplePreset` (``batch_size``,
        ``actor_learning_rate``, ``initial_utd``, ``learning_starts``, ...); the rest comes from the paper's preset
        for this algorithm and the env's observations.
"""
