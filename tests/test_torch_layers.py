"""The backbone's layers: causality, incremental acting, attention and dropout against their textbook forms, the
pre-LN block against torch's encoder layer."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from helpers import TACTILE_SPACE, random_sequences

import apple_envs  # noqa: F401
from sb3_apple.common import attention as attention_module
from sb3_apple.common import torch_layers
from sb3_apple.common.attention import attention, dropout
from sb3_apple.common.torch_layers import Backbone, uses_vision_encoder


@pytest.mark.parametrize("temporal_model", ["transformer", "lstm"])
@pytest.mark.parametrize("space", ["glimpse", "tactile"])
@pytest.mark.parametrize("training", [False, True])
def test_backbone_is_causal(temporal_model, space, training):
    observation_space = TACTILE_SPACE if space == "tactile" else gym.make("apple_envs/CircleSquare-v0").observation_space
    backbone = Backbone(observation_space, temporal_model).train(training)
    assert backbone.encoder.has_vision == (space == "tactile")
    sequences = random_sequences(observation_space, batch=3, steps=9)
    changed = {key: value.clone() for key, value in sequences.items()}
    for key, value in changed.items():
        value[:, 5:] = torch.as_tensor(observation_space[key].sample())  # change o_5 .. o_8
    with torch.no_grad():
        # In training mode, the same seed gives both passes the same dropout masks.
        torch.manual_seed(0)
        states = backbone(sequences)
        torch.manual_seed(0)
        changed_states = backbone(changed)
    torch.testing.assert_close(states[:, :5], changed_states[:, :5])
    assert not torch.allclose(states[:, 5:], changed_states[:, 5:])


@pytest.mark.parametrize("temporal_model", ["transformer", "lstm"])
@pytest.mark.parametrize("space", ["glimpse", "tactile"])
def test_incremental_acting_equals_the_full_recomputation(temporal_model, space):
    from sb3_apple.common.history import EpisodeHistory

    observation_space = TACTILE_SPACE if space == "tactile" else gym.make("apple_envs/CircleSquare-v0").observation_space
    torch.manual_seed(0)
    backbone = Backbone(observation_space, temporal_model, embedding_dims=(16,)).eval()
    incremental, full = (EpisodeHistory(observation_space, 8, 3) for _ in range(2))
    rng = np.random.default_rng(0)
    observation_space.seed(0)
    with torch.no_grad():
        for t in range(20):  # episodes of different lengths that start at different times
            starts = rng.random(3) < 0.2 if t else np.ones(3, bool)
            starts |= incremental.lengths > 8
            samples = [observation_space.sample() for _ in range(3)]
            observation = {key: np.stack([sample[key] for sample in samples]) for key in observation_space.spaces}
            for history in (incremental, full):
                history.start_episodes(starts)
            steps = incremental.append(observation)
            np.testing.assert_array_equal(full.append(observation), steps)
            expected = full.latest_states(backbone, steps, torch.device("cpu"), incremental=False)
            incremental = incremental.copy()  # as predict() carries it
            actual = incremental.latest_states(backbone, steps, torch.device("cpu"))
            torch.testing.assert_close(actual, expected, atol=2e-5, rtol=1e-4)
    with pytest.raises(RuntimeError, match="evaluation mode"):
        backbone.train().step(observation, incremental.cache, torch.as_tensor(steps))


def test_dropout_keeps_each_element_with_probability_1_minus_p():
    kept = dropout(torch.ones(500, 1000), 0.1, training=True)
    assert kept.unique().tolist() == [0.0, pytest.approx(1 / 0.9)]
    keep_rate = (kept > 0).float()
    assert keep_rate.mean().item() == pytest.approx(0.9, abs=3e-3)
    # Each of the four 16-bit lanes of a random integer is uniform, so no position pattern in the mask.
    lanes = keep_rate.reshape(-1, 4).mean(dim=0)
    torch.testing.assert_close(lanes, torch.full((4,), 0.9), atol=5e-3, rtol=0)
    assert torch.equal(dropout(torch.ones(3), 0.1, training=False), torch.ones(3))


@pytest.mark.parametrize("causal", [False, True])
def test_attention_with_dropout_is_the_fused_attention_when_nothing_drops(causal):
    q, k, v = torch.randn(3, 2, 4, 7, 8).unbind(0)
    # p = 1e-9 rounds the drop threshold to 0: the written-out path runs, but keeps every weight.
    written_out = attention(q, k, v, dropout_p=1e-9, causal=causal)
    fused = torch.nn.functional.scaled_dot_product_attention(q, k, v, is_causal=causal)
    torch.testing.assert_close(written_out, fused)


@pytest.mark.parametrize("causal", [False, True])
@pytest.mark.parametrize("shared", [True, False])
def test_cpu_attention_and_its_backward_equal_the_textbook_formula(causal, shared):
    # The CPU path holds the weights keys-first and writes its backward out; both must be softmax(q k^T / sqrt d)
    # with the same dropout masks, and its exact gradient.
    from sb3_apple.common.attention import _keep_mask

    steps, dims = 7, 8
    q, k, v = torch.randn(3, 5, 4, steps, dims, dtype=torch.float64, requires_grad=True).unbind(0)
    torch.manual_seed(1)
    out = attention(q, k, v, dropout_p=0.3, causal=causal, shared_dropout=shared)
    torch.manual_seed(1)
    keep = _keep_mask((steps, steps) if shared else (20, steps, steps), 0.3, q.device)
    keep = keep.reshape((steps, steps) if shared else (5, 4, steps, steps))
    scores = q @ k.transpose(-2, -1) / dims**0.5
    if causal:
        scores = scores.masked_fill(torch.ones(steps, steps, dtype=torch.bool).triu(1), float("-inf"))
    expected = (scores.softmax(-1) * keep) @ v
    torch.testing.assert_close(out, expected)
    grad = torch.randn_like(out)
    ours_grads, textbook_grads = torch.autograd.grad(out, (q, k, v), grad), torch.autograd.grad(expected, (q, k, v), grad)
    for ours, textbook in zip(ours_grads, textbook_grads, strict=True):
        torch.testing.assert_close(ours, textbook)


def test_training_pass_after_an_inference_mode_pass_backpropagates():
    # The positional encoding and the causal mask are cached on first use, which must not pin them as inference tensors.
    observation_space = gym.make("apple_envs/CircleSquare-v0").observation_space
    backbone = Backbone(observation_space, transformer_kwargs={"num_layers": 1}).train()
    sequences = random_sequences(observation_space, batch=2, steps=23)
    torch_layers.sinusoidal_encoding.cache_clear()  # the first use must be the inference-mode pass below
    attention_module._future_keys.cache_clear()
    with torch.inference_mode():
        backbone(sequences)
    backbone(sequences).sum().backward()
    assert backbone.temporal.input_projection.weight.grad is not None


def test_vision_encoder_is_chosen_by_size():
    assert uses_vision_encoder(TACTILE_SPACE["sensor_img"])
    assert not uses_vision_encoder(gym.spaces.Box(0, 1, (5, 5, 3), np.float32))  # a 75-pixel glimpse is flattened
    assert not uses_vision_encoder(TACTILE_SPACE["sensor_pos"])


@pytest.mark.parametrize("causal", [False, True])
def test_pre_ln_block_equals_torchs_transformer_encoder_layer_with_the_same_weights(causal):
    from sb3_apple.common.torch_layers import PreLNBlock

    torch.manual_seed(0)
    width, heads, feedforward, steps = 32, 8, 48, 17
    ours = PreLNBlock(width, heads, feedforward, dropout=0.0, causal=causal).double()
    reference = torch.nn.TransformerEncoderLayer(width, heads, feedforward, dropout=0.0, activation="relu",
                                                 layer_norm_eps=ours.attention_norm.eps,  # Flax's 1e-6
                                                 batch_first=True, norm_first=True).double()
    with torch.no_grad():
        reference.self_attn.in_proj_weight.copy_(ours.qkv.weight)
        reference.self_attn.in_proj_bias.copy_(ours.qkv.bias)
        for theirs, mine in ((reference.self_attn.out_proj, ours.attention_output), (reference.linear1, ours.mlp[0]),
                             (reference.linear2, ours.mlp[3]), (reference.norm1, ours.attention_norm),
                             (reference.norm2, ours.mlp_norm)):
            theirs.weight.copy_(mine.weight)
            theirs.bias.copy_(mine.bias)
    x = torch.randn(5, steps, width, dtype=torch.float64, requires_grad=True)
    mask = torch.nn.Transformer.generate_square_subsequent_mask(steps, dtype=torch.float64) if causal else None
    expected = reference(x, src_mask=mask, is_causal=causal)
    out = ours.train()(x)  # the training path (CPU attention with its written-out backward)
    torch.testing.assert_close(out, expected)
    grad = torch.randn_like(out)
    (ours_grad,) = torch.autograd.grad(out, x, grad)
    (reference_grad,) = torch.autograd.grad(expected, x, grad)
    torch.testing.assert_close(ours_grad, reference_grad)
    weight_grads = torch.autograd.grad(ours(x), [ours.qkv.weight], grad)[0]
    reference_weight_grads = torch.autograd.grad(reference(x, src_mask=mask, is_causal=causal),
                                                 [reference.self_attn.in_proj_weight], grad)[0]
    torch.testing.assert_close(weight_grads, reference_weight_grads)


def test_a_block_restricted_to_its_first_outputs_equals_the_full_block_there():
    """The ViT's last block computes its CLS token alone; values and gradients must be those of the full block."""
    from sb3_apple.common.torch_layers import PreLNBlock, ViTEncoder

    torch.manual_seed(0)
    block = PreLNBlock(32, 8, 32, dropout=0.0, causal=False).double()
    x = torch.randn(6, 17, 32, dtype=torch.float64, requires_grad=True)
    grad = torch.randn(6, 2, 32, dtype=torch.float64)
    restricted, full = block(x, num_outputs=2), block(x)[:, :2]
    torch.testing.assert_close(restricted, full)
    parameters = [x, *block.parameters()]
    for ours, expected in zip(torch.autograd.grad(restricted, parameters, grad),
                              torch.autograd.grad(full, parameters, grad), strict=True):
        torch.testing.assert_close(ours, expected)
    with pytest.raises(ValueError, match="causal attention needs as many queries as keys"):
        PreLNBlock(32, 8, 32, dropout=0.0, causal=True)(x.float(), num_outputs=1)

    vit = ViTEncoder((16, 16, 3), num_layers=2).eval()
    images = torch.randint(0, 256, (5, 16, 16, 3), dtype=torch.uint8)
    tokens = vit.patchify(images.permute(0, 3, 1, 2) / 255.0).flatten(2).transpose(1, 2)
    tokens = torch.cat([vit.cls_token.expand(5, -1, -1), tokens], dim=1) + vit.position_embedding
    torch.testing.assert_close(vit(images), vit.blocks(tokens)[:, 0])
