"""Seeds of ours beside seeds of the authors' released code: when does each seed's training accuracy take off?

A results folder of this kind has a ``results.json`` with ``"theirs": "<method>"`` and ``"steps"``, the runs' length
(plus the usual title, env, protocol, machine, commands, notes), our seeds' ``curve.csv`` under
``<env>/runs/<method>/seed_<n>/`` and the authors' under ``<env>/theirs/<method>/seed_<n>.csv``
(``benchmarks/take_off.py extract`` writes them from their tensorboard files). ``benchmarks/results_page.py`` makes it
a section of ``RESULTS.md``.

The two sides log training accuracy differently, so each window of ``width`` env steps reads them as the earlier
comparison did (``docs/notes/2026-12-16_sac_on_circlesquare_v0_the_authors_code_beside_ours.md``): ours is SB3's mean
over the last 100 training episodes at the window's end (the ``train_accuracy_final`` of ``curve.csv``), theirs the
mean of the values their logger wrote in the window (each a mean over a few training episodes). A seed takes off at
the first window whose value reaches ``threshold``. Spreads are the std over seeds, as elsewhere on the results page.

The signals of the two updates (:data:`SIGNALS`: temperature, entropy, critic and prediction losses, Q) are read the
same way on both sides, as the mean of the values logged in each window: ours from ``signals.csv`` beside each
``curve.csv``, theirs from further columns of their seed's CSV (``benchmarks/take_off.py extract`` writes both). Each
logged value covers the last few updates before it (ours every 68 env steps on CircleSquare, theirs about every 250).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path

import numpy as np

from sb3_apple.experiments.paper import PaperCurves, read_columns

THRESHOLD = 0.8
WINDOW = 2500
# The training signals set side by side, by their column in the extracted CSVs, with their labels
SIGNALS = {
    "alpha": "temperature alpha",
    "entropy": "entropy (-log pi)",
    "critic_loss": "critic loss",
    "prediction_loss": "prediction loss",
    "q_value": "Q(h, a)",
}


@dataclass
class Side:
    """One side's seeds, each as its windows' values (NaN where a seed has no value)."""

    name: str
    seeds: list[str]
    windows: np.ndarray  # (seeds, windows)
    last_steps: np.ndarray | None = None  # (seeds,) the last env step each seed logged

    def take_off(self, ends: np.ndarray, threshold: float) -> list[float]:
        """Per seed, the end of the first window at or above ``threshold`` (NaN if none)."""
        return [float(ends[np.argmax(row >= threshold)]) if np.any(row >= threshold) else float("nan")
                for row in self.windows]


def our_windows(curve: dict[str, np.ndarray], ends: np.ndarray) -> np.ndarray:
    """Our ``train_accuracy_final`` at each window's end; NaN where the curve has no row there (a run evaluated less
    often, or not yet so far)."""
    by_step = dict(zip(curve["step"].astype(int), curve["train_accuracy_final"], strict=True))
    return np.array([by_step.get(int(end), np.nan) for end in ends])


def window_means(curve: dict[str, np.ndarray], column: str, ends: np.ndarray, width: int) -> np.ndarray:
    """The mean of the values of ``column`` logged in each window ``(end - width, end]``; NaN for a window without
    one (the authors' accuracy, and both sides' signals)."""
    values = []
    for end in ends:
        inside = (curve["step"] > end - width) & (curve["step"] <= end) & ~np.isnan(curve[column])
        values.append(float(np.mean(curve[column][inside])) if inside.any() else np.nan)
    return np.array(values)


def seed_curves(folder: Path, meta: dict, our_file: str) -> tuple[dict[str, dict], dict[str, dict]]:
    """``{seed: columns}`` of our seeds' ``our_file`` and of the authors' seed CSVs in a results folder."""
    env_dir, method = folder / meta["env"], meta["theirs"]
    ours = {path.parent.name: read_columns(path) for path in sorted((env_dir / "runs" / method).glob(f"seed_*/{our_file}"))}
    theirs = {path.stem: read_columns(path) for path in sorted((env_dir / "theirs" / method).glob("seed_*.csv"))}
    return ours, theirs


def load_sides(folder: Path, width: int = WINDOW) -> tuple[dict, np.ndarray, Side, Side]:
    """The folder's ``results.json``, the windows' ends (to the longest run's last step) and both sides' windows."""
    meta = json.loads((folder / "results.json").read_text())
    env_dir, method = folder / meta["env"], meta["theirs"]
    ours, theirs = seed_curves(folder, meta, "curve.csv")
    if not ours or not theirs:
        raise FileNotFoundError(f"{folder}: needs our curves under {env_dir / 'runs' / method}/seed_*/curve.csv and "
                                f"theirs under {env_dir / 'theirs' / method}/seed_*.csv (take_off.py extract).")
    last = max(max(c["step"][-1] for c in ours.values()), max(c["step"][-1] for c in theirs.values()))
    ends = np.arange(width, int(last) + 1, width)
    return (meta, ends,
            Side("ours", list(ours), np.array([our_windows(c, ends) for c in ours.values()]),
                 np.array([c["step"][-1] for c in ours.values()])),
            Side("theirs", list(theirs), np.array([window_means(c, "train_accuracy_final", ends, width)
                                                  for c in theirs.values()]),
                 np.array([c["step"][-1] for c in theirs.values()])))


def load_signals(folder: Path, meta: dict, ends: np.ndarray, width: int = WINDOW) -> dict[str, tuple[Side, Side]]:
    """Per signal that both sides logged, our seeds' and the authors' windows (see the module's docstring)."""
    ours, theirs = seed_curves(folder, meta, "signals.csv")
    signals = {}
    for name in SIGNALS:
        our_seeds = {seed: curve for seed, curve in ours.items() if name in curve}
        their_seeds = {seed: curve for seed, curve in theirs.items() if name in curve}
        if our_seeds and their_seeds:
            signals[name] = (
                Side("ours", list(our_seeds), np.array([window_means(c, name, ends, width) for c in our_seeds.values()])),
                Side("theirs", list(their_seeds),
                     np.array([window_means(c, name, ends, width) for c in their_seeds.values()])),
            )
    return signals


def spread(values: np.ndarray) -> str:
    """``mean +- std (seeds)`` of the seeds that have a value."""
    values = values[~np.isnan(values)]
    if len(values) == 0:
        return "-"
    return f"{values.mean():.3f} +- {values.std():.3f} ({len(values)})" if len(values) > 1 else f"{values[0]:.3f} (1)"


def spread_signal(values: np.ndarray) -> str:
    """:func:`spread` in three significant digits, for signals that span decades (the temperature)."""
    values = values[~np.isnan(values)]
    if len(values) == 0:
        return "-"
    return f"{values.mean():.3g} +- {values.std():.2g} ({len(values)})" if len(values) > 1 else f"{values[0]:.3g} (1)"


def kilo(step: float) -> str:
    return "-" if np.isnan(step) else f"{step / 1000:g}K"


def permutation_p(ours: np.ndarray, theirs: np.ndarray) -> tuple[float, int]:
    """Two-sided exact permutation test of the difference in mean take-off step: the share of the ways to split the
    pooled seeds into groups of these sizes whose means differ at least as much as observed, and that number of splits.

    With a few seeds a side no distribution can be assumed, and every split can be counted (20 for 3 + 3 seeds).
    """
    pooled = np.concatenate([ours, theirs])
    observed = abs(ours.mean() - theirs.mean())
    splits = [np.isin(np.arange(len(pooled)), chosen) for chosen in combinations(range(len(pooled)), len(ours))]
    as_far = sum(abs(pooled[split].mean() - pooled[~split].mean()) >= observed - 1e-9 for split in splits)
    return as_far / len(splits), len(splits)


def verdict(ours: list[float], theirs: list[float], threshold: float, alpha: float = 0.05) -> str:
    """Whether our seeds take off earlier or later than theirs by more than the seeds' spread (the pooled std), and
    whether an exact permutation test at level ``alpha`` tells that difference from chance."""
    a, b = np.array(ours), np.array(theirs)
    if len(a) == 0 or len(b) == 0:
        return "No seed of " + ("ours" if len(a) == 0 else "theirs") + " has run its length yet."
    if np.isnan(a).any() or np.isnan(b).any():
        missing = int(np.isnan(a).sum() + np.isnan(b).sum())
        return f"{missing} seed(s) did not reach {threshold} in their runs, so the take-off steps cannot be compared."
    difference = a.mean() - b.mean()
    pooled = float(np.sqrt((a.var() + b.var()) / 2)) if len(a) > 1 and len(b) > 1 else float("nan")
    summary = (f"our seeds reach {threshold} train final at {a.mean() / 1000:.1f}K +- {a.std() / 1000:.1f}K env "
               f"steps (mean +- std over {len(a)} seeds), the authors' at {b.mean() / 1000:.1f}K +- "
               f"{b.std() / 1000:.1f}K ({len(b)} seeds): ours {abs(difference) / 1000:.1f}K "
               f"{'earlier' if difference < 0 else 'later'}")
    if np.isnan(pooled):
        return summary + "; one seed a side gives no spread to compare with."
    p, splits = permutation_p(a, b)
    test = (f"; an exact permutation test of the mean difference (all {splits} splits of the seeds) gives p = {p:.2f}"
            + (f", so at {len(a)} + {len(b)} seeds it is not told from chance." if p > alpha else
               ": a difference to be found in the code."))
    if abs(difference) <= pooled:
        return summary + f", within the seeds' spread ({pooled / 1000:.1f}K, the pooled std): our SAC matches theirs" + test
    return summary + f", more than the seeds' spread ({pooled / 1000:.1f}K, the pooled std)" + test


def counted_verdict(meta: dict, ends: np.ndarray, ours: Side, theirs: Side, threshold: float, width: int) -> str:
    """:func:`verdict` over the seeds that have run the folder's length (``"steps"`` in its ``results.json``; every
    seed without it), naming those short of it (running or stopped): counting a seed only once it takes off would
    favour early take-offs."""
    length = meta.get("steps", 0)
    counted, running = [], []
    for side in (ours, theirs):
        assert side.last_steps is not None, "load_sides records each seed's last step"
        done = side.last_steps > length - width
        counted.append([step for step, ok in zip(side.take_off(ends, threshold), done, strict=True) if ok])
        running += [f"{side.name} {seed.removeprefix('seed_')} (at {last / 1000:.1f}K)"
                    for seed, last, ok in zip(side.seeds, side.last_steps, done, strict=True) if not ok]
    text = verdict(counted[0], counted[1], threshold)
    short = f" Short of the runs' {length / 1000:g}K, not counted: {', '.join(running)}."
    return text + (short if running else "")


def folder_verdict(folder: Path, width: int = WINDOW, threshold: float = THRESHOLD) -> str:
    """The verdict of :func:`report` alone (for the README)."""
    meta, ends, ours, theirs = load_sides(folder, width)
    return counted_verdict(meta, ends, ours, theirs, threshold, width)


def report(folder: Path, paper: PaperCurves, width: int = WINDOW, threshold: float = THRESHOLD,
           plot: bool = True) -> list[str]:
    """The markdown of the folder's comparison (windows table, take-off table, verdict); draws ``take_off.png``."""
    meta, ends, ours, theirs = load_sides(folder, width)
    env, method = meta["env"], meta["theirs"]
    band = paper.curve(env, method, "train_final")
    lines = ["| env steps | ours, train final (seeds) | theirs, train final (seeds) | paper, train final |",
             "|---|---|---|---|"]
    for i, end in enumerate(ends):
        paper_cell = (f"{np.interp(end, band['x'], band['y_mean']):.3f} +- {np.interp(end, band['x'], band['y_std']):.3f}"
                      if band is not None else "-")
        lines.append(f"| {kilo(end)} | {spread(ours.windows[:, i])} | {spread(theirs.windows[:, i])} | {paper_cell} |")
    our_take_off, their_take_off = ours.take_off(ends, threshold), theirs.take_off(ends, threshold)
    lines += ["", f"First window at or above {threshold} train final, per seed:", "",
              "| side | " + " | ".join(["seed"] * max(len(ours.seeds), len(theirs.seeds))) + " |",
              "|---|" + "---|" * max(len(ours.seeds), len(theirs.seeds))]
    for side, steps in ((ours, our_take_off), (theirs, their_take_off)):
        lines.append(f"| {side.name} | " + " | ".join(f"{seed.removeprefix('seed_')}: {kilo(step)}"
                                                        for seed, step in zip(side.seeds, steps, strict=True)) + " |")
    lines += ["", "Verdict: " + counted_verdict(meta, ends, ours, theirs, threshold, width)]
    signals = load_signals(folder, meta, ends, width)
    if signals:
        lines += ["", "The two updates' signals, the mean of the values logged in each window, mean +- std (seeds):", "",
                  "| env steps | " + " | ".join(f"{SIGNALS[name]}, {side}" for name in signals
                                                for side in ("ours", "theirs")) + " |",
                  "|---|" + "---|" * (2 * len(signals))]
        # Every window while the first updates move fast, then every second one.
        for window in np.flatnonzero((ends <= 6 * width) | (ends % (2 * width) == 0)):
            cells = [spread_signal(side.windows[:, window]) for pair in signals.values() for side in pair]
            if any(cell != "-" for cell in cells):
                lines.append(f"| {kilo(ends[window])} | " + " | ".join(cells) + " |")
    if plot:
        draw(folder / env / "take_off.png", ends, ours, theirs, band, threshold, f"{env}, {method}")
        if signals:
            draw_signals(folder / env / "signals.png", ends, signals, f"{env}, {method}: both updates' signals")
    return lines


def draw(path: Path, ends: np.ndarray, ours: Side, theirs: Side, band: dict | None, threshold: float,
         title: str) -> None:
    """Every seed's windows, both sides, over the paper's band and the take-off threshold."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(7, 4))
    if band is not None:
        axes.fill_between(band["x"], band["y_mean"] - band["y_std"], band["y_mean"] + band["y_std"], color="0.85",
                          label="paper, mean +- std (5 seeds)")
    for side, color in ((ours, "tab:blue"), (theirs, "tab:orange")):
        for seed, row in zip(side.seeds, side.windows, strict=True):
            known = ~np.isnan(row)
            axes.plot(ends[known], row[known], color=color, alpha=0.6, lw=1,
                      label=f"{side.name}, {len(side.seeds)} seeds" if seed == side.seeds[0] else None)
    axes.axhline(threshold, color="0.4", ls=":", lw=1)
    axes.set_xlim(0, ends[-1])
    axes.set_xlabel("env steps")
    axes.set_ylabel("train final accuracy")
    axes.set_title(title)
    axes.set_ylim(top=1.0)
    axes.legend(loc="upper left")
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def draw_signals(path: Path, ends: np.ndarray, signals: dict[str, tuple[Side, Side]], title: str) -> None:
    """Every seed's windows of each signal, both sides (the temperature and the critic loss on log axes)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = 2
    rows = -(-len(signals) // columns)
    figure, panels = plt.subplots(rows, columns, figsize=(10, 3.2 * rows), squeeze=False)
    for panel, (name, pair) in zip(panels.flat, signals.items(), strict=False):
        for side, color in zip(pair, ("tab:blue", "tab:orange"), strict=True):
            for seed, row in zip(side.seeds, side.windows, strict=True):
                known = ~np.isnan(row)
                panel.plot(ends[known], row[known], color=color, alpha=0.6, lw=1,
                           label=f"{side.name}, {len(side.seeds)} seeds" if seed == side.seeds[0] else None)
        if name in ("alpha", "critic_loss"):
            panel.set_yscale("log")
        panel.set_xlim(0, ends[-1])
        panel.set_ylabel(SIGNALS[name])
        panel.set_xlabel("env steps")
    for panel in list(panels.flat)[len(signals):]:
        panel.set_visible(False)
    panels.flat[0].legend(loc="upper right")
    figure.suptitle(title)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
