"""``results/stochastic.md``: the planner's ceiling, the noise sweep, the drops, the hypothesis
pair by pair, the door variant and the ladders, from the records of :func:`collect`."""

from __future__ import annotations

from pathlib import Path

from torchrl_jepa.experiment.stochastic.corridor import corridor_cross_ratios
from torchrl_jepa.experiment.stochastic.hypothesis import (
    Z_CRITICAL,
    ceiling_of,
    door_gaps,
    drop_z,
    optimism,
    robustness_gaps,
)
from torchrl_jepa.experiment.stochastic.records import (
    APPROACHES,
    door_runs,
    noise_curves,
    pooled,
)
from torchrl_jepa.experiment.table.run_files import LADDER_ROWS, load_ladder
from torchrl_jepa.io import atomic_write_bytes
from torchrl_jepa.metrics import wilson_interval


def _cell(runs: list[dict]) -> str:
    k, n = pooled(runs)
    lo, hi = wilson_interval(k, n)
    seeds = f", {len(runs)} seeds" if len(runs) > 1 else ""
    return f"{k / n:.2f} [{lo:.2f}, {hi:.2f}]{seeds}"


def _mean(runs: list[dict], key: str) -> str:
    values = [r[key] for r in runs if r.get(key) is not None]
    return f"{sum(values) / len(values):.3f}" if values else "–"


def write_markdown(
    records: list[dict], path: Path, scale: str, ceiling_rows: list[dict] | None = None
) -> Path:
    """``results/stochastic.md``: the planner's ceiling (the rows of ``sweep_stochastic.py
    --stage ceiling``), the noise sweep, the drops, the hypothesis, the door variant and the
    ladders."""
    curves = noise_curves(records)
    levels = sorted({x for c in curves.values() for x in c})
    lines = [f"# Stochastic Wall (WB, fixed layout, scale={scale})", ""]
    lines += ["The paper's conclusion: prediction-based methods should be more robust to"
              " stochasticity than the IQL value, whose expectile is optimistic where chance"
              " decides. σ is the Gaussian noise (px) on every executed step, in the data and"
              " the evaluation; σ = 0 is Table 2's cells.", ""]  # fmt: skip
    lines += ceiling_lines(ceiling_rows)
    if not curves:
        lines += ["No finished run yet.", ""]
    else:
        header = " | ".join(f"σ = {x:g}" for x in levels)
        lines += ["## Success (95 % interval, episodes pooled over seeds)", ""]
        lines += [f"| approach | {header} |", "|---" * (len(levels) + 1) + "|"]
        for a in APPROACHES:
            cells = [_cell(curves[a][x]) if x in curves[a] else "–" for x in levels]
            lines.append(f"| {a} | {' | '.join(cells)} |")
        lines += ["", "## Value quality (Spearman of -V against the noiseless geodesic)", ""]
        lines += [f"| approach | {header} |", "|---" * (len(levels) + 1) + "|"]
        for a in APPROACHES:
            cells = [_mean(curves[a][x], "spearman") if x in curves[a] else "–" for x in levels]
            lines.append(f"| {a} | {' | '.join(cells)} |")
        lines += ["", "## Drop from σ = 0 (two-proportion z)", ""]
        for a in APPROACHES:
            for x in (x for x in levels if x > 0 and x in curves[a] and 0.0 in curves[a]):
                drop, z = drop_z(curves[a][0.0], curves[a][x])
                lines.append(f"- {a}, σ = {x:g}: drop {drop:+.2f} (z {z:.2f})")
        lines += ["", "## The hypothesis, pair by pair", ""]
        lines += [
            "gap = drop of the IQL approach − drop of the prediction-based one (> 0: the"
            " prediction-based one is the more robust); z over the four proportions.",
            "",
        ]
        for g in robustness_gaps(records) or []:
            lines.append(f"- σ = {g['noise']:g}: {g['iql']} vs {g['prediction']}: gap"
                         f" {g['gap']:+.2f}, z {g['z']:.2f}: {g['verdict']}")  # fmt: skip
        if not robustness_gaps(records):
            lines.append("Not checked yet: no pair has both σ = 0 and a σ > 0.")
    lines += ["", *ceiling_share_lines(records, ceiling_rows)]
    lines += [*door_lines(records), *ladder_lines(records)]
    lines.append(
        f"Made by `python recipes/sweep_stochastic.py --render-only` ({len(records)} runs)."
    )
    return atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())


def ceiling_lines(rows: list[dict] | None) -> list[str]:
    if not rows:
        return []
    lines = ["## The planner's ceiling (row (a): true dynamics + true geodesic)", "",
             "| σ | planner | success [95 % CI] |", "|---|---|---|"]  # fmt: skip
    for r in rows:
        lo, hi = r["ci95"]
        lines.append(
            f"| {r['noise']:g} | {r['planner']} | {r['success']:.2f} [{lo:.2f}, {hi:.2f}] |"
        )
    return [*lines, ""]


def ceiling_share_lines(records: list[dict], rows: list[dict] | None) -> list[str]:
    """Each approach's success over the planner's own ceiling at σ (row (a), true dynamics):
    what the learned model loses beyond what the noise costs any planner."""
    curves = noise_curves(records)
    levels = sorted({x for c in curves.values() for x in c if ceiling_of(rows, x)})
    if not levels:
        return []
    lines = ["## Success over the planner's ceiling (row (a) at the same σ)", "",
             "1.00: the learned model loses nothing beyond what the noise costs the planner with"
             " the true dynamics and the true geodesic.", "",
             "| approach | " + " | ".join(f"σ = {x:g}" for x in levels) + " |",
             "|---" * (len(levels) + 1) + "|"]  # fmt: skip
    for a in APPROACHES:
        cells = []
        for x in levels:
            k, n = pooled(curves[a][x]) if x in curves[a] else (0, 0)
            cells.append(f"{k / n / ceiling_of(rows, x):.2f}" if n else "–")
        lines.append(f"| {a} | {' | '.join(cells)} |")
    return [*lines, ""]


def corridor_lines(groups: dict[tuple[str, float | None, float], list[dict]]) -> list[str]:
    """The corridor's exact expectile values (:func:`corridor_cross_ratios`) at the door runs'
    expectiles and p."""
    pairs = sorted({(tau, p) for (_, tau, p) in groups if tau is not None})
    if not pairs:
        return []
    ratios = [(tau, p, *corridor_cross_ratios(tau, p)) for tau, p in pairs]
    text = ", ".join(f"{r:.2f}× at τ {tau:g} (p {p:g})" for tau, p, r, _ in ratios)
    hidden = ", ".join(sorted({f"{h:.2f}× (p {p:g})" for _, p, _, h in ratios}))
    return [f"The same on a 21-cell corridor with a hidden door and random-walk data, exactly"
            f" (`corridor_cross_ratios`, γ 0.98): the τ-expectile value charges a goal across"
            f" the door {text}, the hidden door's expected cost {hidden}.", ""]  # fmt: skip


def door_lines(records: list[dict]) -> list[str]:
    groups = door_runs(records)
    if not groups:
        return ["## Optimism variant (door closed, unseen)", "", "Not run yet.", ""]
    lines = ["## Optimism variant (door closed, unseen)", ""]
    lines += [
        "Spearman against the door-open value (optimistic) and against the expected value; the"
        " cross ratio is what a distance charges a goal across the wall over one on the start's"
        " side at the same geodesic: about 1 for the optimistic value, the expected cost's own"
        " (last column) for a value of the expected cost.",
        "",
        "Reading it: the door's state is drawn once per trajectory (and episode) and never"
        " shown, so a value over the frames meets the door as a fresh chance at every attempt,"
        " and at any τ ≥ 0.5 can expect to pass after a retry or two. The expected cost's ratio is"
        " that of the hidden door (closed for the whole episode), which no expectile of such a"
        " value reaches. And HILP's action-free expectile mixes the data's actions with the"
        " chance: a lower τ moves the value towards the data's random walk as well, not only"
        " towards the expected outcome. So τ is expected to move the cross ratio little here.",
        "",
        *corridor_lines(groups),
    ]
    lines += ["| approach | τ | p | success | solvable success | Spearman open | Spearman expected"
              " | cross ratio | expected cost's |", "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    verdicts = []
    for (a, tau, p), runs in groups.items():
        tau_text = "default" if tau is None else f"{tau:g}"
        lines.append(
            f"| {a} | {tau_text} | {p:g} | {_cell(runs)} | {_mean(runs, 'success_solvable')}"
            f" | {_mean(runs, 'spearman')} | {_mean(runs, 'spearman_expected')}"
            f" | {_mean(runs, 'cross_ratio')} | {_mean(runs, 'cross_ratio_expected')} |"
        )
        verdict = optimism(runs)
        if verdict:
            verdicts.append(f"- {a}, τ {tau_text}: {verdict}")
    gaps = [
        f"- p {g['door_closed']:g}: {g['iql']} (τ {g['expectile'] or 'default'}) vs"
        f" {g['prediction']}: gap {g['gap']:+.2f}, z {g['z']:.2f}:"
        f" {'within noise' if abs(g['z']) < Z_CRITICAL else 'beyond noise'}"
        for g in door_gaps(records)
    ]
    if gaps:
        gaps = ["The hypothesis at the door, on the solvable episodes: gap = the IQL approach's"
                " drop from its door-open σ = 0 cell − the prediction-based one's (> 0: the"
                " prediction-based one is the more robust); z over the four proportions.", "",
                *gaps, ""]  # fmt: skip
    return [*lines, "", *verdicts, *([""] if verdicts else []), *gaps]


def ladder_lines(records: list[dict]) -> list[str]:
    """The ladders of the seed-0 runs at the highest σ that have one."""
    curves = noise_curves(records)
    top = max((x for c in curves.values() for x in c), default=0.0)
    rows = []
    for a in APPROACHES:
        runs = [r for r in curves[a].get(top, []) if r["seed"] == 0] if top > 0 else []
        ladder = load_ladder(runs[0]["run_dir"]) if runs else None
        if ladder:
            cells = " | ".join(f"{ladder[letter]['success']:.2f}" for letter, _ in LADDER_ROWS)
            rows.append(f"| {a} | {cells} |")
    if not rows:
        return []
    head = " | ".join(letter for letter, _ in LADDER_ROWS)
    legend = ("(a) true dynamics + true geodesic, (b) + the optimal value of the run's γ, (c) true"
              " dynamics + the learned distance, (d) the learned predictor + the learned distance"
              " (the run's own loop); a row's drop from the one above is what that part costs.")  # fmt: skip
    return [f"## Ladders at σ = {top:g} (seed 0)", "", legend, "", f"| approach | {head} |",
            "|---" * (len(LADDER_ROWS) + 1) + "|", *rows, ""]  # fmt: skip
