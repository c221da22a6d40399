"""Reproduce a figure of the paper: train every (method, seed), then write, plot and compare the curves.

    sb3-apple reproduce --env CircleSquare-v0 --methods crossq sac rand_act --seeds 0 1 2 \
        --steps 50000 --jobs 2 --out runs/reproduce
    # other seeds for other methods: a second command, plotting the first one's methods beside its own
    sb3-apple reproduce --env CircleSquare-v0 --methods ppo ham --seeds 0 --also crossq \
        --steps 50000 --out runs/reproduce

Each (method, seed) is a resumable run of ``sb3-apple train`` under ``<out>/<env>/runs/<method>/seed_<seed>``; a killed
sweep restarted with the same command continues where it stopped and skips finished runs. The schedules run over
``--schedule-steps``, by default the paper's run length for the env, so that a shorter run matches the paper's curve
at the same step. Evaluations sample actions from the policy (the authors' protocol) on the env's test split where
it has one (``TactileMNIST-v0`` -> ``TactileMNIST-test-v0``: held-out objects, as the paper reports). Outputs, in
the format of ``shared/reference/apple_paper_curves`` (``x, y_mean, y_std`` over seeds):
``<out>/<env>/<method>/{train,eval}_{final,avg}.csv`` and ``eval_{metric}_vec.csv`` (per glance, at the last step),
``<out>/<env>/curves.png`` and ``.svg`` (ours solid, dotted where it is a training curve, drawn from the same kind of
episodes as the paper's curve; the paper's dashed), and a summary table on stdout. ``--metric correct_label_prob``
(or any other metric of the runs' ``curve.csv``) files its curves and figure beside those, named with its short name
(``eval_final_clp.csv``, ``curves_clp.png``). ``--report`` trains nothing: it files, draws and summarizes the runs'
curves as they stand, runs still in progress included (each seed contributes the points that all share)::

    sb3-apple reproduce --env TactileMNIST-v0 --methods sac rand_act --out runs/tactile --report
"""

from __future__ import annotations

import argparse
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from sb3_apple.cli.common import HelpFormatter, add_run_arguments, parse_overrides
from sb3_apple.experiments.methods import METHODS
from sb3_apple.experiments.paper import PAPER_STEPS, PaperCurves, default_paper_curves, read_columns
from sb3_apple.experiments.training import train_run

# Which metric each env's curves show
CURVE_METRIC = {"TactileMNISTVolume-v0": "error", "Toolbox-v0": "error", "CircleSquareHideAndSeek-v0": "base_return"}
# Metrics with one value per evaluation (no final/average, no training twin), filed as <metric>.csv
SCALAR_METRICS = {"base_return"}
SHORT_NAMES = {"accuracy": "acc", "correct_label_prob": "clp"}
# The metrics of the paper's figures keep the reference files' names; the files and figure of any other metric
# (--metric correct_label_prob: eval_final_clp.csv, curves_clp.png) carry its short name, so both sets coexist.
FIGURE_METRICS = {"accuracy", *CURVE_METRIC.values()}


def file_suffix(metric: str) -> str:
    return "" if metric in FIGURE_METRICS else f"_{SHORT_NAMES.get(metric, metric)}"


def curve_panels(metric: str) -> list[tuple[str, list[str]]]:
    """The plot's panels: a title and the curve names it shows (the first that exists of ours, and of the paper's)."""
    if metric in SCALAR_METRICS:
        return [(metric.replace("_", " "), [metric])]
    suffix = file_suffix(metric)
    return [(f"{kind} {metric}", [f"eval_{kind}{suffix}", f"train_{kind}{suffix}"]) for kind in ("final", "avg")]


def curve_columns(metric: str) -> dict[str, str]:
    """Curve name (the reference file's stem) -> the column of our curve.csv that it averages."""
    if metric in SCALAR_METRICS:
        return {metric: metric}
    return {f"{prefix}_{kind}{file_suffix(metric)}": f"{column_prefix}{metric}_{kind}"
            for prefix, column_prefix in (("eval", ""), ("train", "train_")) for kind in ("final", "avg")}


def first_paper_curve(
    paper: PaperCurves, env: str, method: str, names: list[str]
) -> tuple[str, dict[str, np.ndarray]] | None:
    """The first of ``names`` that the paper has a curve of for (env, method), with that curve."""
    for name in names:
        curve = paper.curve(env, method, name)
        if curve is not None:
            return name, curve
    return None


def ours_beside_paper(
    paper: PaperCurves, env: str, env_dir: Path, method: str, names: list[str]
) -> tuple[str | None, tuple[str, dict[str, np.ndarray]] | None]:
    """Which of our curves to draw beside which of the paper's: ours of the same kind of episodes as the paper's
    (CircleSquare's published curves are of training episodes) where we have it, else the first of ``names`` we
    have."""
    found = first_paper_curve(paper, env, method, names)
    candidates = [found[0], *names] if found else names
    return next((name for name in candidates if (env_dir / method / f"{name}.csv").exists()), None), found


def write_curve(path: Path, x: np.ndarray, values: np.ndarray) -> None:
    """``values`` of shape (seeds, points) -> the reference format ``x, y_mean, y_std``, written atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(path.name + ".tmp")
    with temporary.open("w") as file:
        file.write("x,y_mean,y_std\n")
        for xi, mean, std in zip(x, values.mean(axis=0), values.std(axis=0), strict=False):
            file.write(f"{xi:.18e},{mean:.18e},{std:.18e}\n")
    os.replace(temporary, path)


def aggregate(env_dir: Path, method: str, seeds: list[int], metric: str) -> dict[str, Path]:
    """Average the seeds' curves of one method into the reference format; returns the written files."""
    curves = [read_columns(env_dir / "runs" / method / f"seed_{seed}" / "curve.csv") for seed in seeds]
    curves = [c for c in curves if c]
    if not curves:
        return {}
    length = min(len(c["step"]) for c in curves)  # seeds still running contribute the points they share
    x = curves[0]["step"][:length]
    written = {}
    for name, column in curve_columns(metric).items():
        if all(column in c for c in curves):
            path = env_dir / method / f"{name}.csv"
            write_curve(path, x, np.stack([c[column][:length] for c in curves]))
            written[name] = path
    glance_columns = sorted(k for k in curves[0] if k.startswith(f"{metric}_glance_"))
    if glance_columns:
        short = SHORT_NAMES.get(metric, metric)
        last = np.stack([[c[k][length - 1] for k in glance_columns] for c in curves])
        path = env_dir / method / f"eval_{short}_vec.csv"
        write_curve(path, np.arange(len(glance_columns), dtype=float), last)
        written["eval_vec"] = path
    return written


def plot(env: str, env_dir: Path, methods: list[str], metric: str, paper: PaperCurves) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    panels = curve_panels(metric)
    figure, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4), sharey=True, squeeze=False)
    axes = axes[0]
    our_last_step = max(
        (read_columns(path)["x"][-1] for method in methods for name in curve_columns(metric)
         if (path := env_dir / method / f"{name}.csv").exists()),
        default=0,
    )
    for axis, (title, names) in zip(axes, panels, strict=False):
        for index, method in enumerate(methods):
            color = f"C{index}"
            our_name, found = ours_beside_paper(paper, env, env_dir, method, names)
            if our_name is not None:
                curve = read_columns(env_dir / method / f"{our_name}.csv")
                axis.plot(curve["x"], curve["y_mean"], color=color, label=f"{method} ({our_name}, ours)",
                          linestyle=":" if our_name.startswith("train") else "-")
                axis.fill_between(curve["x"], curve["y_mean"] - curve["y_std"], curve["y_mean"] + curve["y_std"],
                                  color=color, alpha=0.2, linewidth=0)
            if found is not None:
                paper_name, theirs = found
                axis.plot(theirs["x"], theirs["y_mean"], color=color, linestyle="--",
                          label=f"{method} ({paper_name}, paper)")
                axis.fill_between(theirs["x"], theirs["y_mean"] - theirs["y_std"],
                                  theirs["y_mean"] + theirs["y_std"], color=color, alpha=0.1)
        if our_last_step:
            # Zoom on the steps we ran, with some of the paper's curve beyond them for context.
            axis.set_xlim(0, our_last_step * 1.5)
        axis.set_title(f"{env}: {title}")
        axis.set_xlabel("env steps")
        axis.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x / 1e3:g}K"))  # 6-digit ticks overlap
        axis.grid(alpha=0.3)
    axes[0].set_ylabel(metric)
    axes[-1].legend(fontsize=7)
    figure.tight_layout()
    paths = [env_dir / f"curves{file_suffix(metric)}.{kind}" for kind in ("png", "svg")]
    for path in paths:
        figure.savefig(path, dpi=120)
    plt.close(figure)
    return paths


def summary(env: str, env_dir: Path, methods: list[str], metric: str, paper: PaperCurves) -> list[str]:
    """Ours against the paper's at our last step (the paper's curve interpolated there; "n/a" where the paper has no
    such curve, "no --paper-curves" without the paper's data)."""
    lines = [f"{'method':<14} {'curve':<16} {'steps':>8} {'ours':>16} {'paper':>20}"]
    for method in methods:
        for name in curve_columns(metric):
            ours = env_dir / method / f"{name}.csv"
            if not ours.exists():
                continue
            curve = read_columns(ours)
            step, mean, std = curve["x"][-1], curve["y_mean"][-1], curve["y_std"][-1]
            found = first_paper_curve(paper, env, method, list(dict.fromkeys([name, name.replace("eval", "train")])))
            paper_text = "n/a" if paper.folder is not None else "no --paper-curves"
            if found is not None:
                paper_name, theirs = found
                # The paper's training curve stands in where it has no evaluation curve; the label says so.
                paper_text = f"{np.interp(step, theirs['x'], theirs['y_mean']):.3f}" + (
                    f" ({paper_name})" if paper_name != name else "")
            lines.append(f"{method:<14} {name:<16} {int(step):>8} {mean:>9.3f} +- {std:.3f} {paper_text:>20}")
    return lines


def train_all(run_args: list[tuple], backend: str, jobs: int) -> None:
    """Train (or resume) every run of the grid: on a Ray cluster, in ``jobs`` local processes, or one by one."""
    if backend == "ray":
        try:
            import ray
        except ImportError:
            raise SystemExit("--backend ray needs Ray: pip install 'sb3-apple[sweep]'") from None
        ray.init(ignore_reinit_error=True)
        remote = ray.remote(num_cpus=1)(train_run)
        ray.get([remote.remote(*call) for call in run_args])
    elif jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            list(pool.map(train_run, *zip(*run_args, strict=False)))
    else:
        for call in run_args:
            train_run(*call)


def main(argv: list[str] | None = None, prog: str | None = None) -> None:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--env", default="CircleSquare-v0", help="env id (the paper's figure)")
    parser.add_argument("--methods", nargs="+", default=["crossq"], choices=sorted(METHODS),
                        help="the paper's method names")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0], help="seeds of every method")
    parser.add_argument("--steps", type=int, help="env steps per run (needed unless --report)")
    parser.add_argument("--schedule-steps", type=int, default=None,
                        help="horizon of the UTD/LR schedules (default: the paper's run length for --env)")
    parser.add_argument("--out", type=Path, required=True, help="sweep folder (re-running the command resumes it)")
    parser.add_argument("--jobs", type=int, default=1, help="runs in parallel processes")
    add_run_arguments(parser)
    parser.add_argument("--backend", choices=["processes", "ray"], default="processes",
                        help="where the runs go: local processes (--jobs) or a Ray cluster")
    parser.add_argument("--paper-curves", type=Path, default=default_paper_curves(),
                        help="the paper's apple_paper_curves folder, drawn dashed and summarized beside ours "
                             "(default: shared/reference/apple_paper_curves beside this checkout, if it is there)")
    parser.add_argument("--metric", default=None,
                        help="the curve.csv metric to average, draw and summarize (default: the paper's for --env, "
                             "e.g. accuracy; correct_label_prob writes *_clp.csv and curves_clp.png beside it)")
    parser.add_argument("--also", nargs="*", default=[], choices=sorted(METHODS),
                        help="methods aggregated by an earlier command (e.g. with other seeds): drawn and summarized "
                             "beside --methods, not trained")
    parser.add_argument("--report", action="store_true",
                        help="train nothing: file, draw and summarize the runs' curves as they stand (running ones too)")
    args = parser.parse_args(argv)
    if args.steps is None and not args.report:
        parser.error("--steps is required to train; pass --report to summarize the runs as they stand")
    paper = PaperCurves(args.paper_curves)
    if paper.folder is None:
        print("The paper's curves are not at hand (pass --paper-curves): only ours are drawn and summarized.")
    env_dir = args.out / args.env
    if not args.report:
        schedule_steps = args.schedule_steps or PAPER_STEPS.get(args.env, args.steps)
        overrides, env_kwargs = parse_overrides(args.override), parse_overrides(args.env_kwargs)
        run_args = [
            (method, args.env, args.steps, env_dir / "runs" / method / f"seed_{seed}", seed, schedule_steps,
             args.eval_every, args.eval_episodes, args.checkpoint_every, overrides, env_kwargs)
            for method in args.methods for seed in args.seeds
        ]
        train_all(run_args, args.backend, args.jobs)

    metric = args.metric or CURVE_METRIC.get(args.env, "accuracy")
    written = [aggregate(env_dir, method, args.seeds, metric) for method in args.methods]
    if not any(written):
        columns = sorted({column for method in args.methods for seed in args.seeds
                          for column in read_columns(env_dir / "runs" / method / f"seed_{seed}" / "curve.csv")})
        metrics = sorted({column.removeprefix("train_").rsplit("_", 1)[0] for column in columns
                          if column.endswith(("_final", "_avg"))} | (set(columns) & SCALAR_METRICS))
        raise SystemExit(f"--metric {metric}: no run of {args.methods} has such a column in its curve.csv; "
                         f"its metrics are {metrics}.")
    shown = [*args.also, *(method for method in args.methods if method not in args.also)]
    plot(args.env, env_dir, shown, metric, paper)
    print("\n".join(summary(args.env, env_dir, shown, metric, paper)))


if __name__ == "__main__":
    main()
