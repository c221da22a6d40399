"""Can a run's predictor learn from the touches in its replay buffer? Train the prediction loss alone and watch.

    python benchmarks/predictor_probe.py --model ckpt.zip --buffer ckpt_replay_buffer.npz --method sac \\
        --updates 30000 --learning-rate 3e-4 --eval-every 3000 --out probe_sac.csv
    python benchmarks/predictor_probe.py --model ckpt.zip --buffer other_run_replay_buffer.npz --method sac ...

From the saved model's weights and optimizer state, only the prediction loss is stepped (the path that APPLE-RND
and APPLE-GRID train by: backbone and prediction head, through the actor's optimizer), at a constant learning rate,
on batches of the buffer's episodes; the critics, the actor head and the temperature stay as saved, and no new
episode is collected. The newest ``--holdout`` episodes of the buffer are never trained on: every ``--eval-every``
updates the predictor is scored on them as in training (all of an episode's observations at once, causally): the
env's loss at the final step and over all steps, and for a classification task the probability it gives the true
label. Held-out episodes come from the run's own latest policy, but show digits of the training split.

What it tells apart: a run whose predictor sits at uniform either lacks touches that teach, or has not yet been
given the optimisation to learn from them (a warm-up, a low rate). The summed learning rate (updates x rate) at
which a probe leaves uniform can be set beside the summed rate at which another run's predictor left it. A second
probe from the same weights on another run's buffer (the same env, e.g. rand_act's) compares what the two runs'
touches teach, at one rate, from one start.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sb3_apple.common.buffers import EpisodeBatch
from sb3_apple.cli.common import HelpFormatter
from sb3_apple.experiments.methods import METHODS

EVAL_CHUNK = 64  # held-out episodes per forward pass: bounds the memory of scoring a few hundred episodes


def held_out_scores(model: Any, batch: EpisodeBatch) -> dict[str, float]:
    """The predictor's loss (final step, all steps) on ``batch``, and for discrete targets the true label's
    probability; scored in eval mode (no dropout, running statistics), as evaluation acts."""
    policy, layout = model.policy, model.target_layout
    policy.set_training_mode(False)
    losses, probabilities = [], []
    with torch.no_grad():
        for start in range(0, len(batch.mask), EVAL_CHUNK):
            rows = slice(start, start + EVAL_CHUNK)
            acted_on = {key: value[rows, :-1] for key, value in batch.observations.items()}
            predictions = policy.prediction_head(policy.backbone(acted_on))
            losses.append(layout.torch_loss(predictions, batch.targets[rows], batch.weights[rows]))
            if layout.is_discrete:
                logits = predictions.reshape(*batch.weights[rows].shape, -1)
                probabilities.append(logits.softmax(-1).gather(-1, batch.targets[rows][..., None])[..., 0])
    mask = batch.mask
    last = (mask.sum(dim=1) - 1, torch.arange(len(mask)))
    scores = {}
    for name, values in (("loss", losses), ("correct_label_prob", probabilities)):
        if values:
            per_step = torch.cat(values)
            scores[f"{name}_final"] = float(per_step[last[1], last[0]].mean())
            scores[f"{name}_avg"] = float(per_step[mask].mean())
    return scores


def probe(
    model: Any, updates: int, eval_every: int, learning_rate: float, holdout: int, seed: int = 0
) -> list[dict[str, float]]:
    """Step ``model``'s prediction loss ``updates`` times on its replay buffer, all but its newest ``holdout``
    episodes, at ``learning_rate``; score the held-out episodes at the start and every ``eval_every`` updates."""
    buffer = model.replay_buffer
    held_out_slots = buffer.newest_finished_slots(holdout)
    train_slots = buffer.finished_slots()
    train_slots = train_slots[~torch.isin(train_slots, held_out_slots)]
    if len(train_slots) == 0:
        raise SystemExit(f"The buffer holds {buffer.num_episodes} episodes, all held out; lower --holdout.")
    held_out = buffer.episodes(held_out_slots)
    # The update's predictor-only path, one prediction step per update.
    model.trains_actor, model.trains_critic, model.pure_rl = False, False, False
    model.policy_delay = 1
    model.preset = model.preset.override(actor_steps_per_round=1)
    for group in model.policy.actor_optimizer.param_groups:
        group["lr"] = learning_rate
    generator = torch.Generator(device=buffer.device).manual_seed(seed)
    rows = [{"update": 0, "summed_learning_rate": 0.0, **held_out_scores(model, held_out)}]
    print(_row_text(rows[-1]), flush=True)
    for update in range(1, updates + 1):
        model.policy.set_training_mode(True)
        picks = torch.randint(len(train_slots), (model.batch_size,), device=buffer.device, generator=generator)
        model._update(buffer.episodes(train_slots[picks]))
        if update % eval_every == 0 or update == updates:
            model._train_stats = {}  # the update records its losses for the logger, which the probe has not
            rows.append({"update": update, "summed_learning_rate": update * learning_rate,
                         **held_out_scores(model, held_out)})
            print(_row_text(rows[-1]), flush=True)
    return rows


def _row_text(row: dict[str, float]) -> str:
    return " ".join(f"{key} {value:.6g}" for key, value in row.items())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--model", type=Path, required=True, help="a saved model (.zip), the probe's start")
    parser.add_argument("--buffer", type=Path, required=True, help="a replay buffer (.npz) of a run on the same env")
    parser.add_argument("--method", choices=sorted(METHODS), default="sac", help="the method that saved the model")
    parser.add_argument("--updates", type=int, default=30000, help="prediction-loss steps")
    parser.add_argument("--learning-rate", type=float, default=3e-4, help="constant rate of those steps")
    parser.add_argument("--eval-every", type=int, default=3000, help="updates between scorings of the held-out set")
    parser.add_argument("--holdout", type=int, default=512, help="newest episodes of the buffer, never trained on")
    parser.add_argument("--seed", type=int, default=0, help="seed of the batches' sampling")
    parser.add_argument("--out", type=Path, help="a CSV file to write the rows to as well")
    args = parser.parse_args()

    torch.manual_seed(args.seed)
    model = METHODS[args.method].algorithm.load(args.model)
    model.load_replay_buffer(args.buffer)
    print(f"{args.buffer}: {model.replay_buffer.num_episodes} episodes, {args.holdout} held out; "
          f"batch {model.batch_size} episodes, learning rate {args.learning_rate:g}", flush=True)
    rows = probe(model, args.updates, args.eval_every, args.learning_rate, args.holdout, args.seed)
    if args.out is not None:
        with args.out.open("w", newline="") as file:
            writer = csv.DictWriter(file, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows({key: np.format_float_positional(value, 6) if isinstance(value, float) else value
                              for key, value in row.items()} for row in rows)


if __name__ == "__main__":
    main()
