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
    :param buffer_size: Replay capacity in transitions; default: 3M with a vision encoder, else the whole run.
    :param transformer_kwargs: Overrides of the causal transformer (``model_dim``, ``num_layers``, ...).
    :param vit_kwargs: Overrides of the ViT encoder (``patch_size``, ``width``, ...).
    :param policy_kwargs: Overrides of the policy's constructor arguments.
    :param tensorboard_log: TensorBoard log folder.
    :param verbose: 0 silent, 1 SB3's progress tables.
    :param seed: Random seed.
    :param device: ``"auto"``, ``"cpu"`` or ``"cuda"``.
    :param preset_overrides: Any field of :class:`sb3_apple.common.presets.ApplePreset` (``batch_size``,
        ``actor_learning_rate``, ``initial_utd``, ``learning_starts``, ...); the rest comes from the paper's preset
        for this algorithm and the env's observations.
"""
