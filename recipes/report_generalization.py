"""The generalisation ablation: every run under ``results/generalization/runs`` in one table.

    python recipes/report_generalization.py                       # results/generalization.md + .png
    python recipes/report_generalization.py --runs DIR --out DIR

A run directory is ``RUNS/<split>/<approach>/<variant>-seed<k>`` (``split``: ``wb-val``, the
selection split of ``task.layout=validation``; ``wb-random``, the held-out layouts), holding the
recipe's ``metrics.json`` (and ``config.json``) and, when the ladder was run, ``diagnosis/
ladder.json`` (or only its row (c), ``diagnose_planning.py --rows c --name ladder_c``: row (d)
is then the run's own evaluation). The table (split, approach, variant, seed → success with its
95 % interval, ladder (c) / (d), the predictor's relative error on the evaluation / the data's layouts (the
recipe's ``prediction_quality``, or ``diagnosis/prediction_planner.json`` of
``recipes/measure_prediction.py --actions planner``), its one-step error on steps the middle
wall stopped / on free steps, over a free step (``diagnosis/prediction_kinds.json`` of
``measure_prediction.py --name prediction_kinds``: the data's walks), Spearman, probe R² of the
position, CPU minutes) and the data curves (:func:`data_curves`) go between the markers
``<!-- ablation:begin -->`` / ``<!-- ablation:end -->`` of ``OUT/generalization.md``; the figure
(success per variant and split, with the ladder's (c) beside it) is ``OUT/generalization.png``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from torchrl_jepa.experiment.identity import (
    ADDED_KEY_DEFAULTS,
    STREAM_DATA_KEYS,
    is_under,
    result_config,
)
from torchrl_jepa.experiment.table.run_files import ladder_rows, load_ladder, load_metrics
from torchrl_jepa.io import atomic_write, atomic_write_bytes

BEGIN, END = "<!-- ablation:begin -->", "<!-- ablation:end -->"
HEADER = (
    "| split | approach | variant | seed | success [95 % CI] | ladder (c) / (d) (problems)"
    " | predictor error, relative: evaluation / data layouts | one step at the wall / free"
    " | Spearman | probe R² position | train + eval min |\n|---|---|---|---|---|---|---|---|---|---|---|"
)
#: the predictor measured without planning, planner-like candidates: the recipe's own
#: (``metrics.json``) or, for runs older than it, ``recipes/measure_prediction.py --actions planner``'s
PREDICTION_REPORT = "prediction_planner.json"
#: the one-step error per kind of step on the data's walks, the evaluation layouts
#: (``recipes/measure_prediction.py --name prediction_kinds``)
KINDS_REPORT = "prediction_kinds.json"
#: a row-(c)-only ladder (``diagnose_planning.py RUN --rows c --name ladder_c``)
ROW_C_REPORT = "ladder_c"
#: the settings a data curve varies: runs of a split and approach that agree on every other
#: setting (the seeds aside) are the points of one curve
CURVE_KEYS = ("task.train_layouts", "data.num_trajectories", "data.source",
              *STREAM_DATA_KEYS)  # fmt: skip
CURVE_HEADER = (
    "| split | approach | variants | layouts in the data's pool | trajectories (distinct) |"
    " per layout | seeds | success, pooled [95 % CI] | ladder (c) / (d), pooled |"
    "\n|---|---|---|---|---|---|---|---|---|"
)


def _runs(root: Path) -> list[tuple[str, str, str, Path]]:
    """``(split, approach, variant-seedK, path)`` of every finished run under ``root``."""
    found = []
    for metrics in sorted(root.glob("*/*/*/metrics.json")):
        run = metrics.parent
        if load_metrics(run) is not None:
            found.append((run.parent.parent.name, run.parent.name, run.name, run))
    return found


def _read_json(path: Path) -> dict | None:
    """A JSON report, None where it is missing or unreadable."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def source_ladder(run: Path, m: dict) -> dict | None:
    """For a run started from another's encoder phase (``budget.encoder_from``, a path ending in
    ``<split>/<approach>/<name>``), the ladder of that source among the table's runs: its row (c)
    is this run's too (the same encoder and distance, bit for bit)."""
    source = (m.get("budget") or {}).get("encoder_from")
    if not source:
        return None
    return load_ladder(run.parents[2].joinpath(*Path(source).parts[-3:]))


def _rungs(run: Path, mpc: dict) -> dict | None:
    """The run's ladder rows ``{"(c)": row, "(d)": row or None}`` (each ``success``,
    ``episodes``): the full ladder's, or a row-(c)-only ladder's beside the run's own evaluation
    as row (d) when both are on the same problems (the same number of episodes); None without a
    ladder."""
    if ladder := load_ladder(run):
        return {"(c)": ladder["(c)"], "(d)": ladder["(d)"]}
    row_c = (ladder_rows(run, ROW_C_REPORT) or {}).get("(c)")
    if not row_c:
        return None
    own = row_c["episodes"] == mpc.get("episodes")
    return {
        "(c)": row_c,
        "(d)": {"success": mpc["success_rate"], "episodes": mpc["episodes"]} if own else None,
    }


def _row(split: str, approach: str, name: str, run: Path) -> tuple[str, dict]:
    m = load_metrics(run)
    mpc, sec = m["mpc"], m["seconds"]
    variant, _, seed = name.rpartition("-seed")
    ladder = _rungs(run, mpc)
    rungs = "–"
    if ladder:
        d = f"{ladder['(d)']['success']:.2f}" if ladder["(d)"] else "–"
        rungs = f"{ladder['(c)']['success']:.2f} / {d} ({ladder['(c)']['episodes']})"
    if not ladder and (source := source_ladder(run, m)):
        rungs = f"{source['(c)']['success']:.2f} (the source's) / –"
    predicted = m.get("prediction_quality") or _read_json(run / "diagnosis" / PREDICTION_REPORT)
    predictor = (
        f"{predicted['eval']['relative_error']:.2f} / {predicted['train']['relative_error']:.2f}"
        if predicted
        else "–"
    )
    kinds = (_read_json(run / "diagnosis" / KINDS_REPORT) or {}).get("eval", {}).get("one_step")
    at_wall = (
        f"{kinds['wall']['relative']:.2f} / {kinds['free']['relative']:.2f}"
        if kinds and kinds.get("wall") and kinds["wall"]["relative"] is not None
        else "–"
    )
    quality = (m.get("value_quality") or {}).get("spearman")
    probe = (m.get("latent_probe") or {}).get("position_r2")
    minutes = (sec.get("train", 0) + sec.get("eval", 0)) / 60
    line = (
        f"| {split} | {approach} | {variant} | {seed} | **{mpc['success_rate']:.2f}**"
        f" [{mpc['success_ci95_low']:.2f}, {mpc['success_ci95_high']:.2f}] | {rungs}"
        f" | {predictor} | {at_wall} | "
        + (f"{quality:.2f}" if quality is not None else "–")
        + " | "
        + (f"{probe:.2f}" if probe is not None else "–")
        + f" | {minutes:.0f} |"
    )
    return line, {"label": f"{split}\n{approach} {variant}", "mpc": mpc, "ladder": ladder}


POOLED_HEADER = (
    "| split | approach | variant | seeds | success, pooled [95 % CI] | per seed"
    " | ladder (c) / (d), pooled |\n|---|---|---|---|---|---|---|"
)


def _pooled_rungs(ladders: list[dict]) -> str:
    """Rows (c) / (d) of :func:`_rungs` ladders, each with its episodes pooled over the
    ladders that have it ("–" for a row none has; "–" without a ladder)."""
    from torchrl_jepa.metrics import pooled_successes

    if not ladders:
        return "–"
    rates = []
    for row in ("(c)", "(d)"):
        rows = [ladder[row] for ladder in ladders if ladder[row]]
        wins, episodes = pooled_successes(rows) if rows else (0, 0)
        rates.append(f"{wins / episodes:.2f}" if episodes else "–")
    return " / ".join(rates)


def _pooled(runs: list[tuple[str, str, str, Path]]) -> list[str]:
    """One line per (split, approach, variant) with two seeds or more: the success of their
    episodes pooled (95 % Wilson interval), each seed's, and the ladders' rows (c) and (d) pooled."""
    from collections import defaultdict

    from torchrl_jepa.metrics import pooled_successes, wilson_interval

    groups: dict[tuple[str, str, str], list[tuple[str, Path]]] = defaultdict(list)
    for split, approach, name, run in runs:
        variant, _, seed = name.rpartition("-seed")
        groups[(split, approach, variant)].append((seed, run))
    lines = []
    for (split, approach, variant), seeded in sorted(groups.items()):
        if len(seeded) < 2:
            continue
        mpcs = [load_metrics(run)["mpc"] for _, run in seeded]
        wins, episodes = pooled_successes(mpcs, rate="success_rate")
        low, high = wilson_interval(wins, episodes)
        each = ", ".join(f"{m['success_rate']:.2f}" for m in mpcs)
        ladders = [
            rungs for (_, run), m in zip(seeded, mpcs, strict=True) if (rungs := _rungs(run, m))
        ]
        rung = _pooled_rungs(ladders)
        if ladders:
            rung += f" ({len(ladders)} seed{'s' if len(ladders) > 1 else ''})"
        lines.append(
            f"| {split} | {approach} | {variant} | {len(seeded)} | **{wins / episodes:.2f}**"
            f" [{low:.2f}, {high:.2f}] | {each} | {rung} |"
        )
    return lines


def _data_pool(config: dict) -> int:
    """The number of layouts (Wall) or mazes a run's data is drawn from: its task's
    ``layouts("train")``, built from the run's stored task options."""
    from torchrl_jepa.tasks import get_task

    options = {k: v for k, v in config["task"].items() if k != "name"}
    return len(get_task(config["task"]["name"], **options).layouts("train"))


def data_curves(runs: list[tuple[str, str, str, Path]]) -> list[str]:
    """The data curves (PLDM's training-maps curve): the runs of one split and approach whose
    settings differ only in :data:`CURVE_KEYS` (and the seeds), one line per data setting with
    two settings or more: the layouts the data is drawn from, the distinct trajectories of the
    run, the trajectories per layout, success and the ladders pooled over its seeds."""
    from collections import defaultdict

    from torchrl_jepa.metrics import pooled_successes, wilson_interval

    curves: dict[tuple, dict[tuple, list]] = defaultdict(lambda: defaultdict(list))
    for split, approach, name, run in runs:
        m = load_metrics(run)
        if "config" not in m:
            continue
        flat = {**ADDED_KEY_DEFAULTS, **result_config(m["config"])}
        rest = sorted((k, json.dumps(v)) for k, v in flat.items()
                      if not is_under(k, (*CURVE_KEYS, "seed", "data.seed")))  # fmt: skip
        data = m["config"]["data"]
        trajectories = (m.get("budget") or {}).get("distinct_trajectories")
        if trajectories is None and data.get("source", "disk") == "disk":
            trajectories = data["num_trajectories"]  # runs from before the budget said it
        if trajectories is None:
            continue
        point = (_data_pool(m["config"]), int(trajectories))
        curves[(split, approach, tuple(rest))][point].append((name, run, m["mpc"]))
    lines = []
    for (split, approach, _), points in sorted(curves.items(), key=lambda kv: kv[0][:2]):
        if len(points) < 2:
            continue
        for (pool, trajectories), seeded in sorted(points.items()):
            wins, episodes = pooled_successes([m for *_, m in seeded], rate="success_rate")
            low, high = wilson_interval(wins, episodes)
            ladders = [rungs for _, run, m in seeded if (rungs := _rungs(run, m))]
            rung = _pooled_rungs(ladders)
            variants = ", ".join(sorted({name.rpartition("-seed")[0] for name, *_ in seeded}))
            lines.append(
                f"| {split} | {approach} | {variants} | {pool} | {trajectories}"
                f" | {trajectories / pool:.1f} | {len(seeded)} | **{wins / episodes:.2f}**"
                f" [{low:.2f}, {high:.2f}] | {rung} |"
            )
    return lines


def _figure(points: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(points)), 3.8))
    x = range(len(points))
    rates = [p["mpc"]["success_rate"] for p in points]
    low = [r - p["mpc"]["success_ci95_low"] for r, p in zip(rates, points, strict=True)]
    high = [p["mpc"]["success_ci95_high"] - r for r, p in zip(rates, points, strict=True)]
    ax.bar(
        x,
        rates,
        yerr=[low, high],
        capsize=3,
        color="tab:blue",
        label="success (the run's evaluation)",
    )
    rungs = [(i, p["ladder"]["(c)"]["success"]) for i, p in enumerate(points) if p["ladder"]]
    if rungs:
        ax.scatter(*zip(*rungs, strict=True), marker="_", s=400, color="tab:red",
                   label="ladder (c): true dynamics + learned distance", zorder=3)  # fmt: skip
    ax.axhline(0.9, color="grey", ls="--", lw=0.8)
    ax.set_xticks(list(x), [p["label"] for p in points], fontsize=7)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate")
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=120))
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--runs", type=Path, default=Path("results/generalization/runs"))
    parser.add_argument("--out", type=Path, default=Path("results"))
    args = parser.parse_args(argv)
    runs = _runs(args.runs)
    if not runs:
        raise SystemExit(f"error: no finished run under {args.runs}")
    rows = [_row(*r) for r in runs]
    table = "\n".join([HEADER, *(line for line, _ in rows)])
    pooled = _pooled(runs)
    if pooled:
        table += "\n\nPooled over seeds (the variants run with two seeds or more):\n\n"
        table += "\n".join([POOLED_HEADER, *pooled])
    curves = data_curves(runs)
    if curves:
        table += "\n\nData curves (runs that differ only in their data; seeds pooled):\n\n"
        table += "\n".join([CURVE_HEADER, *curves])
    report = args.out / "generalization.md"
    text = report.read_text() if report.exists() else f"# Generalisation\n\n{BEGIN}\n{END}\n"
    if BEGIN not in text or END not in text:
        raise SystemExit(f"error: {report} has no {BEGIN} ... {END} block")
    head, rest = text.split(BEGIN, 1)
    atomic_write_bytes(report, f"{head}{BEGIN}\n{table}\n{END}{rest.split(END, 1)[1]}".encode())
    _figure([p for _, p in rows], args.out / "generalization.png")
    print(f"{report}: {len(rows)} runs; figure {args.out / 'generalization.png'}")


if __name__ == "__main__":
    main()
