"""Write ``benchmarks/RESULTS.md``, the results page, from the committed curves, so that no table drifts from its data.

    python benchmarks/results_page.py            # rewrites benchmarks/RESULTS.md and the README's results table
    python benchmarks/results_page.py --check    # exits 1 if either is not what the data gives

Each folder of ``benchmarks/results/`` with a ``results.json`` (title, env, methods, protocol, machine, wall time,
commands, notes; ``readme_env``, how the README's table names its env where the env alone would mislead) becomes a
section: one table of every method at the last step all its seeds reached (ours mean +- std over seeds, the
paper's 5-seed mean +- std interpolated at the same step) and the folder's overlay plots (``curves.png``, drawn by
``sb3-apple report``, and ``curves_clp.png`` of p(true label) where the folder has one, from ``--metric
correct_label_prob``). Where the env's folder has a ``constant_prediction.csv`` (``benchmarks/constant_prediction.py
--out``), the table adds a constant prediction's metric on the same episodes. A folder whose ``results.json`` names
``theirs`` sets our seeds beside the authors' code instead (``sb3_apple.experiments.take_off``; plots
``take_off.png`` and ``signals.png``, drawn by ``benchmarks/take_off.py report``). ``speed.csv`` becomes the speed
table and ``open_questions.md`` closes the page.
Folders under ``superseded/`` are listed, not tabulated.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

from sb3_apple.cli.common import HelpFormatter
from sb3_apple.experiments import take_off
from sb3_apple.experiments.paper import PaperCurves, default_paper_curves, read_columns

RESULTS = Path(__file__).resolve().parent / "results"
PAGE = Path(__file__).resolve().parent / "RESULTS.md"
README = Path(__file__).resolve().parents[1] / "README.md"
CONSTANT = "constant_prediction.csv"
TABLE_START, TABLE_END = "<!-- results-table -->", "<!-- /results-table -->"
# The metric of each env's figures in the paper (accuracy elsewhere), and whether lower is better
METRICS = {"TactileMNISTVolume-v0": "error", "Toolbox-v0": "error"}


def seed_curves(env_dir: Path, method: str) -> list[dict[str, np.ndarray]]:
    return [read_columns(path) for path in sorted((env_dir / "runs" / method).glob("seed_*/curve.csv"))]


def at_step(curves: list[dict[str, np.ndarray]], column: str, step: float) -> str:
    values = [float(np.interp(step, c["step"], c[column])) for c in curves if column in c]
    if not values:
        return "-"
    return f"{np.mean(values):.3f} +- {np.std(values):.3f}" if len(values) > 1 else f"{values[0]:.3f}"


def paper_at(paper: PaperCurves, env: str, method: str, kind: str, step: float) -> str:
    curve = paper.curve(env, method, f"{kind}_final")
    if curve is None:
        return "-"
    return f"{np.interp(step, curve['x'], curve['y_mean']):.3f} +- {np.interp(step, curve['x'], curve['y_std']):.3f}"


def constant_at(env_dir: Path, metric: str, step: float) -> str:
    """The constant prediction's eval final metric on the episodes of the evaluation at ``step``
    (``constant_prediction.csv``, written by ``benchmarks/constant_prediction.py --out``), or "-"."""
    path = env_dir / CONSTANT
    if not path.exists():
        return "-"
    columns = read_columns(path)
    values = columns[f"{metric}_final"][columns["step"] == step]  # one per run seed it was computed for
    return f"{values.mean():.3f}" if len(values) else "-"


def rows(folder: Path, paper: PaperCurves, constant: bool = False) -> list[list[str]]:
    """One row per method of the folder: method, seeds, env steps, ours eval final (and, for accuracy, the eval
    probability of the true label), ours train final, the paper's eval / train final, all at the last step that every
    seed reached; with ``constant``, then the constant prediction's eval final on the same episodes (see
    :func:`constant_at`)."""
    meta = json.loads((folder / "results.json").read_text())
    env = meta["env"]
    metric = METRICS.get(env, "accuracy")
    table = []
    for method in meta["methods"]:
        curves = seed_curves(folder / env, method)
        if not curves:
            table.append([method, "0", "-", "(no row yet)", "", "", "", "", *([""] if constant else [])])
            continue
        step = min(c["step"][-1] for c in curves)
        label_prob = at_step(curves, "correct_label_prob_final", step) if metric == "accuracy" else "-"
        table.append([method, str(len(curves)), f"{int(step / 1000)}K", at_step(curves, f"{metric}_final", step),
                      label_prob, at_step(curves, f"train_{metric}_final", step),
                      paper_at(paper, env, method, "eval", step),
                      paper_at(paper, env, method, "train", step),
                      *([constant_at(folder / env, metric, step)] if constant else [])])
    return table


def section(folder: Path, paper: PaperCurves) -> list[str]:
    meta = json.loads((folder / "results.json").read_text())
    env = meta["env"]
    env_dir = folder / env
    metric = METRICS.get(env, "accuracy")
    lines = [f"## {meta['title']}", "", f"Protocol: {meta['protocol']}.", "", f"Machine: {meta['machine']}.", ""]
    if "theirs" in meta:
        lines += take_off.report(folder, paper, plot=False)
        plots = [env_dir / "take_off.png", env_dir / "signals.png"]
    else:
        # Each evaluation draws its own episodes; a constant prediction on the same ones says what its row is worth.
        constant = (env_dir / CONSTANT).exists()
        lines += [
            f"| method | seeds | env steps | ours, eval final {metric} | ours, eval final p(true label) | "
            f"ours, train final {metric} | paper, eval final | paper, train final | "
            + ("constant prediction, same episodes | " if constant else "") + "wall time |",
            "|---|---|---|---|---|---|---|---|" + ("---|" if constant else "") + "---|",
        ]
        for row in rows(folder, paper, constant):
            lines.append("| " + " | ".join([*row, meta["wall_time"].get(row[0], "-")]) + " |")
        # curves_clp.png (``sb3-apple report --metric correct_label_prob``): p(true label), where accuracy is unclear
        plots = [env_dir / "curves.png", env_dir / "curves_clp.png"]
    for plot in plots:
        if plot.exists():
            lines += ["", f"![{env}]({plot.relative_to(PAGE.parent).as_posix()})"]
    lines += ["", "Commands:", "", *(f"    {command}" for command in meta["commands"]), ""]
    lines += ["Details: " + ", ".join(f"[{Path(note).stem}](../{note})" for note in meta["notes"]) + ".", ""]
    return lines


def speed_table() -> list[str]:
    with (RESULTS / "speed.csv").open() as file:
        rows = list(csv.DictReader(file))
    lines = ["## Speed", "", "Ratios measured side by side, in one run on one box (`benchmarks/results/speed.csv`).", "",
             "| date | CPU | what | ours | theirs | ratio | command | details |", "|---|---|---|---|---|---|---|---|"]
    for row in rows:
        lines.append(f"| {row['date']} | {row['cpu']} | {row['what']} | {row['ours']} | {row['theirs']} | "
                     f"{row['ratio']} | `{row['command']}` | [note](../{row['note']}) |")
    return [*lines, ""]


def page(paper: PaperCurves) -> str:
    lines = [
        "# Results",
        "",
        "Generated by `python benchmarks/results_page.py` from the curves committed under `benchmarks/results/`; do "
        "not edit by hand. \"Eval\" is the evaluation episodes of our runs, \"train\" SB3's mean over the last 100 "
        "training episodes; final = the metric at the episode's last step. Accuracy counts a step as correct when "
        "the predicted probability of the true label exceeds 1/K (as the paper, ap_gym and tactile-mnist count it), "
        "so a predictor that has learned nothing, at p(true label) = 1/K, scores near 0.5 on balanced classes "
        "wherever its small biases fall; read accuracy with p(true label). The paper's numbers are its published "
        "5-seed curves (`shared/reference/apple_paper_curves`) interpolated at our step. How each run was made, and "
        "what was tried on the way: `docs/notes/`.",
        "",
    ]
    for folder in current_folders():
        lines += section(folder, paper)
    lines += speed_table()
    lines += [*(RESULTS / "open_questions.md").read_text().strip().splitlines(), ""]
    superseded = sorted(p.name for p in (RESULTS / "superseded").iterdir() if p.is_dir() or p.suffix == ".csv")
    lines += ["## Superseded curves", "",
              "Measured on earlier defaults or digits and kept as they were (each folder's README says why): "
              + ", ".join(f"`superseded/{name}`" for name in superseded) + ".", ""]
    return "\n".join(lines)


def current_folders() -> list[Path]:
    return sorted((f for f in RESULTS.iterdir() if (f / "results.json").exists()),
                  key=lambda f: (f.name != "circle_square", f.name))


def readme_table(paper: PaperCurves) -> str:
    """The README's results table: every row of the page, one line each."""
    lines = ["| env | method | seeds | env steps | ours, eval final | ours, eval p(true label) | ours, train final | "
             "paper, eval final | paper, train final |", "|---|---|---|---|---|---|---|---|---|"]
    verdicts = []
    for folder in current_folders():
        meta = json.loads((folder / "results.json").read_text())
        if "theirs" in meta:
            verdicts.append(f"{meta['title']}: {take_off.folder_verdict(folder)}")
            continue
        env = meta.get("readme_env", meta["env"])
        lines += ["| " + " | ".join([env, *row]) + " |" for row in rows(folder, paper) if row[1] != "0"]
    return "\n".join([*lines, *(f"\n{verdict}" for verdict in verdicts)])


def readme(paper: PaperCurves) -> str:
    text = README.read_text()
    start, end = text.index(TABLE_START) + len(TABLE_START), text.index(TABLE_END)
    return text[:start] + "\n" + readme_table(paper) + "\n" + text[end:]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--paper-curves", type=Path, default=default_paper_curves(),
                        help="the paper's apple_paper_curves folder (default: shared/reference beside this checkout)")
    parser.add_argument("--check", action="store_true", help="compare with the committed page instead of writing it")
    args = parser.parse_args()
    paper = PaperCurves(args.paper_curves)
    if paper.folder is None:
        raise SystemExit("The paper's curves are needed for the page's paper columns: pass --paper-curves.")
    written = {PAGE: page(paper), README: readme(paper)}
    if args.check:
        stale = [str(path) for path, text in written.items() if path.read_text() != text]
        if stale:
            sys.exit(f"{', '.join(stale)}: not what the committed curves give; run python benchmarks/results_page.py")
        return
    for path, text in written.items():
        path.write_text(text)
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
