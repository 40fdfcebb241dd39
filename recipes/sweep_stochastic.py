"""The stochastic Wall experiment (issue #41, the paper's conclusion), its report and figure.

    python recipes/sweep_stochastic.py --stage ceiling    # the planner's ceiling at sigma 0, 1, 2 (minutes)
    python recipes/sweep_stochastic.py                    # stage noise: 4 approaches x sigma 1, 2; seed 0
    python recipes/sweep_stochastic.py --stage seeds      # seeds 1, 2 where the approaches separate most
    python recipes/sweep_stochastic.py --stage door       # the optimism variant (a door closed, unseen)
    python recipes/sweep_stochastic.py --stage ladders    # a ladder per approach at the highest sigma
    python recipes/sweep_stochastic.py --dry-run          # print the commands, run nothing
    python recipes/sweep_stochastic.py --render-only      # results/stochastic.{md,png} from finished runs

The paper's conclusion: "Prediction-based methods are indeed expected to be more robust to
stochasticity ... whereas our IQL approach is known to be biased in random environments" (an
expectile τ → 1 estimates the best reachable outcome, not the expected one). The experiment, on WB
with its fixed layout at ``--scale`` (Table 2's budget):

* **ceiling**: the ladder's row (a) (true dynamics + true geodesic) at each σ, no training:
  what planning can reach at all. Measured (AMD EPYC, AVX2; 50 episodes): σ 0 / 1 / 2 / 3 px →
  1.00 / 1.00 / 0.78 / 0.48 with the expected cost, 1.00 / 1.00 / 0.82 / 0.46 with the mean path;
  hence the default levels 1 (the noise alone costs nothing) and 2 (it costs a fifth).
* **noise**: VF, VF_quasi (IQL), Regressive and pred_VCReg at ``task.noise`` σ in ``--noise`` px
  (Gaussian noise on every executed step, in the data and the evaluation alike), seed 0. σ = 0 is
  Table 2's own cells (``--table-runs``), never rerun.
* **seeds**: seeds 1 and 2 of the four at the σ where their drops from σ = 0 are the furthest
  apart (:func:`separating_level`).
* **door**: ``task.door_closed`` p (``--door``): the door is closed, unseen, in a fraction p of
  the trajectories and episodes. VF_quasi at the expectiles ``--expectiles`` and pred_VCReg; the
  value quality against the optimistic (door-open) and, where the run has it, the expected value.
* **ladders**: ``recipes/diagnose_planning.py`` on the seed-0 run of each approach at the highest σ.

Each run is one ``offline_vf_jepa.py`` call (finished runs are skipped), in
``<outputs>/<task label>/<approach>/<scale>[-tau<τ>]-seed<k>`` (the label names σ and p, e.g.
``wb-fixed-noise1``), ``--jobs`` at a time with one thread each. The report reads every finished run
under ``--outputs`` and ``--table-runs`` whose directory has that name pattern, so the runs of
other variants (``table-paper_iqe-seed0``) are never mixed in.

``results/stochastic.md`` has success (95 % interval over the pooled episodes) and Spearman per
approach and σ, each approach's drop from σ = 0 with its z, and the hypothesis checked pair by pair
(:func:`robustness_gaps`: an IQL approach's drop minus a prediction-based one's, z over the four
proportions); ``results/stochastic.png`` draws success and value quality against σ and the door
variant beside them.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import subprocess
import sys
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from torchrl_jepa.experiment.table.run_files import LADDER_ROWS, load_ladder, load_metrics
from torchrl_jepa.io import atomic_write_bytes, atomic_write_json
from torchrl_jepa.metrics import pooled_successes, two_proportion_z, wilson_interval

ROOT = Path(__file__).resolve().parent
STAGES = ("ceiling", "noise", "seeds", "door", "ladders")
IQL = ("VF", "VF_quasi")  # the expectile value: optimistic where chance decides
PREDICTION = ("pred_VCReg", "Regressive")  # prediction / regression: no expectile
APPROACHES = (*IQL, *PREDICTION)
DOOR_APPROACHES = ("VF_quasi", "pred_VCReg")
Z_CRITICAL = 1.96  # |z| from which a difference counts as beyond noise (5 %, two-sided)
RUN_NAME = re.compile(r"^(?P<scale>[a-z]+)(-tau(?P<tau>[0-9.]+))?-seed(?P<seed>[0-9]+)$")


@dataclass(frozen=True)
class Job:
    """One run of the experiment: an approach on WB with step noise σ and a door closed with
    probability p, at an expectile τ (None: the approach's default), for one seed."""

    approach: str
    noise: float = 0.0
    door_closed: float = 0.0
    expectile: float | None = None
    seed: int = 0

    @property
    def label(self) -> str:
        """The task's label (``Task.label``: ``wb-fixed``, ``wb-fixed-noise1``, ...)."""
        from torchrl_jepa.tasks import get_task

        return get_task("wb", layout="fixed", noise=self.noise, door_closed=self.door_closed).label

    def run_dir(self, outputs: Path, scale: str) -> Path:
        tau = "" if self.expectile is None else f"-tau{self.expectile:g}"
        return outputs / self.label / self.approach / f"{scale}{tau}-seed{self.seed}"

    def overrides(self, outputs: Path, scale: str) -> list[str]:
        """The ``offline_vf_jepa.py`` overrides of this run (one training thread)."""
        out = ["task=wb", "task.layout=fixed", f"task.noise={self.noise:g}"]
        out += [f"task.door_closed={self.door_closed:g}", f"approach={self.approach}"]
        if self.expectile is not None:
            out.append(f"train.loss.value.expectile={self.expectile:g}")
        out += [f"seed={self.seed}", f"scale={scale}", "logger=csv", "train.threads=1"]
        return [*out, "eval.curve_steps=[]", f"run_dir={self.run_dir(outputs, scale)}"]


def noise_jobs(levels: list[float], seeds: list[int]) -> list[Job]:
    """The noise sweep: the four approaches at each σ > 0 (σ = 0 is Table 2's cells)."""
    return [Job(a, noise=s, seed=k) for s in levels if s > 0 for a in APPROACHES for k in seeds]


def door_jobs(p: float, expectiles: list[float], seed: int = 0) -> list[Job]:
    """The optimism variant: VF_quasi at each expectile and pred_VCReg, the door closed w.p. p."""
    jobs = [Job("VF_quasi", door_closed=p, expectile=t, seed=seed) for t in expectiles]
    return [*jobs, Job("pred_VCReg", door_closed=p, seed=seed)]


# --------------------------------------------------------------------------- records


def collect(roots: list[Path], scale: str) -> list[dict]:
    """Finished runs of the experiment under ``roots`` as flat records: WB, fixed layout,
    ``scale``, a run directory named ``<scale>[-tau<τ>]-seed<k>`` (see the module doc)."""
    from torchrl_jepa import compat

    records, seen = [], set()
    for root in roots:
        for path in sorted(root.glob("**/metrics.json")):
            name = RUN_NAME.match(path.parent.name)
            metrics = load_metrics(path.parent)
            if name is None or name["scale"] != scale or metrics is None:
                continue  # not <scale>[-tau<τ>]-seed<k>: another experiment's run
            if metrics.get("scale") != scale:
                continue
            config = compat.renamed_keys(metrics["config"])
            task = config["task"]
            if task.get("name") != "wb" or task.get("layout", "fixed") != "fixed":
                continue
            mpc, quality = metrics["mpc"], metrics.get("value_quality") or {}
            record = {
                "approach": metrics["approach"],
                "noise": float(task.get("noise", 0.0)),
                "door_closed": float(task.get("door_closed", 0.0)),
                "expectile": float(name["tau"]) if name["tau"] else None,
                "seed": int(metrics["seed"]),
                "success": float(mpc["success_rate"]),
                "episodes": int(mpc["episodes"]),
                "success_solvable": mpc.get("success_rate_solvable"),
                "solvable_fraction": mpc.get("solvable_fraction"),
                "spearman": quality.get("spearman"),
                "spearman_cross": quality.get("spearman_cross"),
                "spearman_expected": quality.get("spearman_expected"),
                "cross_ratio": quality.get("cross_ratio"),
                "cross_ratio_expected": quality.get("cross_ratio_expected"),
                "run_dir": path.parent,
            }
            key = tuple(record[k] for k in ("approach", "noise", "door_closed", "expectile"))
            if (*key, record["seed"]) in seen:  # the same run committed and in outputs/
                continue
            seen.add((*key, record["seed"]))
            records.append(record)
    return records


pooled = pooled_successes  # (successes, episodes) of runs, episodes pooled over seeds


def noise_curves(records: list[dict]) -> dict[str, dict[float, list[dict]]]:
    """``{approach: {σ: [runs]}}`` of the noise sweep (door open, default expectile)."""
    curves: dict[str, dict[float, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for r in records:
        if r["approach"] in APPROACHES and r["door_closed"] == 0 and r["expectile"] is None:
            curves[r["approach"]][r["noise"]].append(r)
    return curves


def separating_level(records: list[dict]) -> float | None:
    """The σ > 0 where the approaches' robustness differs most: the spread (max - min) of their
    drops from σ = 0 (seed 0 at σ against σ = 0 pooled over seeds), of the levels every approach
    has run; None before that. Drops, not successes: at σ = 0 the approaches already differ
    (pred_VCReg's 0.60 against the VF family's 0.98), and that gap says nothing of the noise."""
    curves = noise_curves(records)
    if not curves or any(0.0 not in curves[a] for a in APPROACHES):
        return None
    levels = set.intersection(*(set(curves[a]) for a in APPROACHES))
    spread = {}
    for level in sorted(x for x in levels if x > 0):
        first = [[r for r in curves[a][level] if r["seed"] == 0] for a in APPROACHES]
        if all(first):
            drops = [
                drop_z(curves[a][0.0], runs[:1])[0]
                for a, runs in zip(APPROACHES, first, strict=True)
            ]
            spread[level] = max(drops) - min(drops)
    return max(spread, key=lambda x: (spread[x], x)) if spread else None


def drop_z(clean: list[dict], noisy: list[dict]) -> tuple[float, float]:
    """``(drop, z)``: success at σ = 0 minus at σ, and its two-proportion z (pooled episodes)."""
    (k0, n0), (k1, n1) = pooled(clean), pooled(noisy)
    return k0 / n0 - k1 / n1, two_proportion_z(k0, n0, k1, n1)


def difference_of_drops_z(iql: tuple[list, list], pred: tuple[list, list]) -> tuple[float, float]:
    """``(gap, z)``: the IQL approach's drop minus the prediction-based one's (> 0: prediction
    is the more robust, the paper's hypothesis) and its z over the four independent
    proportions (unpooled variances; 0 when all four are 0 or 1)."""
    rates, var = [], 0.0
    for runs in (*iql, *pred):
        k, n = pooled(runs)
        rates.append(k / n)
        var += (k / n) * (1 - k / n) / n
    gap = (rates[0] - rates[1]) - (rates[2] - rates[3])
    return gap, (gap / math.sqrt(var) if var > 0 else 0.0)


def robustness_gaps(records: list[dict]) -> list[dict]:
    """Per σ > 0 and pair (IQL approach, prediction-based approach) with both curves at 0 and σ:
    ``gap`` (drop of IQL minus drop of the other), its ``z`` and the ``verdict``."""
    curves, out = noise_curves(records), []
    levels = sorted({x for c in curves.values() for x in c if x > 0})
    for level in levels:
        for a in IQL:
            for b in PREDICTION:
                if not all(x in curves[y] for y in (a, b) for x in (0.0, level)):
                    continue
                gap, z = difference_of_drops_z(
                    (curves[a][0.0], curves[a][level]), (curves[b][0.0], curves[b][level])
                )
                if abs(z) < Z_CRITICAL:
                    verdict = "within noise"
                else:
                    verdict = "supports the hypothesis" if gap > 0 else "against the hypothesis"
                    gain = -drop_z(curves[b][0.0], curves[b][level])[0]
                    if gap > 0 and gain > 0:  # not the IQL value's loss: the other one's gain
                        verdict += f"; {b} gains with the noise ({gain:+.2f})"
                out.append({"noise": level, "iql": a, "prediction": b, "gap": gap, "z": z,
                            "verdict": verdict})  # fmt: skip
    return out


# --------------------------------------------------------------------------- report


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
    """``results/stochastic.md``: the planner's ceiling (:func:`ceiling`), the noise sweep, the
    drops, the hypothesis, the door variant and the ladders."""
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


def door_runs(records: list[dict]) -> dict[tuple[str, float | None, float], list[dict]]:
    """``{(approach, τ, p): [runs]}`` of the door variant (p > 0, no step noise), ordered by
    approach, then τ (the default first)."""
    groups: dict[tuple[str, float | None, float], list[dict]] = defaultdict(list)
    for r in records:
        if r["door_closed"] > 0 and r["noise"] == 0:
            groups[(r["approach"], r["expectile"], r["door_closed"])].append(r)
    return dict(sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1] or 0)))


def corridor_cross_ratios(
    tau: float, p: float, gamma: float = 0.98, cells: int = 21
) -> tuple[float, float]:
    """What the door variant can show, on a corridor: ``(expectile's, hidden door's)``.

    A random walk (±1, staying at the ends) on ``cells`` cells with a door after the middle cell,
    closed w.p. ``p`` for a whole episode and unseen. A value over positions sees the door pass
    w.p. 1 - p at *every* attempt; its exact τ-expectile value (cost 1[s ≠ g], V(g, g) = 0 as a
    distance's) is iterated to its fixed point. Returns the cost of a goal ``d = cells // 2``
    cells away across the door over that of one on the same side, for that value and for the
    hidden door's expected cost (never reached when closed: 1 / (1 - γ))."""
    import numpy as np

    half = cells // 2  # the door is between cells half and half + 1
    kernel = np.zeros((cells, cells))
    for s in range(cells):
        for move in (-1, 1):
            t = min(max(s + move, 0), cells - 1)
            if {s, t} == {half, half + 1}:
                kernel[s, t] += 0.5 * (1 - p)
                kernel[s, s] += 0.5 * p
            else:
                kernel[s, t] += 0.5
    cost = 1.0 - np.eye(cells)  # [s, g]
    value = np.zeros((cells, cells))  # V[s, g]
    for _ in range(100_000):  # contraction γ; one weighted-mean step of the expectile per sweep
        target = -cost[:, None, :] + gamma * value[None, :, :]  # [s, s', g]
        weight = kernel[:, :, None] * np.where(target > value[:, None, :], tau, 1 - tau)
        new = (weight * target).sum(1) / weight.sum(1)
        np.fill_diagonal(new, 0.0)
        done = np.abs(new - value).max() < 1e-10
        value = new
        if done:
            break
    d, start = half, half - half // 2
    same, cross = -value[0, d], -value[start, start + d]
    reach = (1 - gamma**d) / (1 - gamma)
    return float(cross / same), float((p / (1 - gamma) + (1 - p) * reach) / reach)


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


def solvable(runs: list[dict]) -> list[dict]:
    """The runs restricted to their solvable episodes (``success``, ``episodes`` of those)."""
    return [
        {
            "success": r["success_solvable"],
            "episodes": round(r["solvable_fraction"] * r["episodes"]),
        }
        for r in runs
        if r.get("success_solvable") is not None and r.get("solvable_fraction")
    ]


def door_gaps(records: list[dict]) -> list[dict]:
    """Per door group of an IQL approach and of a prediction-based one (same p): the drop of
    each from its own door-open σ = 0 cell on the solvable episodes (a closed door makes the
    others unsolvable for everyone), the IQL one's minus the other's (``gap`` > 0: the
    prediction-based one is the more robust) and its ``z``."""
    curves, groups, out = noise_curves(records), door_runs(records), []
    for (a, tau, p), iql_runs in groups.items():
        for (b, _, q), pred_runs in groups.items():
            if a not in IQL or b not in PREDICTION or q != p:
                continue
            if not (0.0 in curves[a] and 0.0 in curves[b] and solvable(iql_runs)
                    and solvable(pred_runs)):  # fmt: skip
                continue
            gap, z = difference_of_drops_z(
                (curves[a][0.0], solvable(iql_runs)), (curves[b][0.0], solvable(pred_runs))
            )
            out.append({"iql": a, "expectile": tau, "prediction": b, "door_closed": p,
                        "gap": gap, "z": z})  # fmt: skip
    return out


def optimism(runs: list[dict]) -> str | None:
    """Whether the runs' mean cross ratio is nearer the optimistic value's 1 or the expected
    cost's (None without both)."""
    ratio = [r["cross_ratio"] for r in runs if r.get("cross_ratio") is not None]
    expected = [
        r["cross_ratio_expected"] for r in runs if r.get("cross_ratio_expected") is not None
    ]
    if not ratio or not expected:
        return None
    ratio_mean, expected_mean = sum(ratio) / len(ratio), sum(expected) / len(expected)
    nearer = "optimistic" if abs(ratio_mean - 1) < abs(ratio_mean - expected_mean) else "expected"
    return (
        f"cross ratio {ratio_mean:.2f}, nearer the {nearer} value's (1 against {expected_mean:.2f})"
    )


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


def plot(records: list[dict], path: Path, ceiling_rows: list[dict] | None = None) -> Path:
    """Success and value quality against σ per approach (95 % Wilson interval of the pooled
    episodes; Spearman's spread over seeds) beside the planner's ceiling (:func:`ceiling_of`),
    and the door variant's success (all episodes, the solvable ones) and Spearmans."""
    from torchrl_jepa.tasks.plots import plt, save_figure

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    curves = noise_curves(records)
    at = sorted({r["noise"] for r in ceiling_rows or []})
    if at:
        axes[0].plot(at, [ceiling_of(ceiling_rows, x) for x in at], ":", color="0.5", lw=2,
                     label="ceiling (true model)")  # fmt: skip
    for a in APPROACHES:
        if not curves.get(a):
            continue
        xs = sorted(curves[a])
        rates = [pooled(curves[a][x])[0] / pooled(curves[a][x])[1] for x in xs]
        lo_hi = [wilson_interval(*pooled(curves[a][x])) for x in xs]
        err = [[r - lo for r, (lo, _) in zip(rates, lo_hi, strict=True)],
               [hi - r for r, (_, hi) in zip(rates, lo_hi, strict=True)]]  # fmt: skip
        style = "o-" if a in IQL else "s--"
        axes[0].errorbar(xs, rates, yerr=err, fmt=style, capsize=3, label=a)
        rho = [[r["spearman"] for r in curves[a][x] if r["spearman"] is not None] for x in xs]
        keep = [i for i, v in enumerate(rho) if v]
        axes[1].plot([xs[i] for i in keep], [sum(rho[i]) / len(rho[i]) for i in keep], style,
                     label=a)  # fmt: skip
    for ax, ylabel in zip(
        axes[:2], ("planning success", "Spearman (noiseless geodesic)"), strict=True
    ):
        ax.set_xlabel("step noise σ (px)")
        ax.set_ylabel(ylabel)
        ax.set_ylim(0, 1.02)
        if curves:
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "not run", ha="center", va="center", transform=ax.transAxes)
    groups = list(door_runs(records).items())
    names = [f"{a}\nτ {t:g}" if t is not None else a for (a, t, _), _ in groups]
    width = 0.2
    for i, (key, label) in enumerate(
        (
            ("success", "success"),
            ("success_solvable", "success, solvable"),
            ("spearman", "Spearman open"),
            ("spearman_expected", "Spearman expected"),
        )
    ):
        values = [
            sum(v) / len(v) if (v := [r[key] for r in runs if r.get(key) is not None]) else 0.0
            for _, runs in groups
        ]
        axes[2].bar([j + (i - 1.5) * width for j in range(len(groups))], values, width, label=label)
    axes[2].set_xticks(range(len(groups)), names, fontsize=8)
    axes[2].set_ylim(0, 1.25)  # room for the legend above the bars
    axes[2].set_title("door closed, unseen" + (f" (p = {groups[0][0][2]:g})" if groups else ""))
    if groups:
        axes[2].legend(fontsize=8, ncol=2, loc="upper center")
    else:
        axes[2].text(0.5, 0.5, "not run", ha="center", va="center", transform=axes[2].transAxes)
    fig.suptitle("Stochastic Wall (WB, fixed layout)")
    path.parent.mkdir(parents=True, exist_ok=True)
    return Path(save_figure(fig, path))


# --------------------------------------------------------------------------- launching


def prepare_dataset(job: Job, scale: str) -> Path:
    """Generate a job's dataset once, before parallel runs could race to write it."""
    from torchrl_jepa.experiment import dataset_path, make_dataset

    run = _compose(job, scale)
    make_dataset(run)
    return dataset_path(run)


def _compose(job: Job, scale: str):
    """The validated run config of ``job`` (its recipe overrides at ``scale``)."""
    from hydra import compose, initialize_config_dir

    from torchrl_jepa.experiment import load_config
    from torchrl_jepa.experiment.resolvers import register_config_resolvers

    register_config_resolvers()
    overrides = [o for o in job.overrides(Path("outputs"), scale) if not o.startswith("run_dir")]
    with initialize_config_dir(config_dir=str(ROOT / "config"), version_base="1.3"):
        return load_config(compose("offline_vf_jepa", overrides=overrides))


def launch(jobs: list[Job], args: argparse.Namespace) -> None:
    """Run the unfinished jobs, ``args.jobs`` at a time (datasets prepared first, in turn)."""
    todo = [j for j in jobs if load_metrics(j.run_dir(args.outputs, args.scale)) is None]
    print(f"{len(jobs)} runs, {len(jobs) - len(todo)} finished, {len(todo)} to run")
    commands = [[sys.executable, str(ROOT / "offline_vf_jepa.py"),
                 *j.overrides(args.outputs, args.scale), *args.extra] for j in todo]  # fmt: skip
    for command in commands:
        print("  " + " ".join(command[1:]))
    if args.dry_run or not todo:
        return
    for label, job in {j.label: j for j in todo}.items():
        print(f"  data {label}: {prepare_dataset(job, args.scale)}")
    with ThreadPoolExecutor(max(1, args.jobs)) as pool:
        codes = list(pool.map(lambda c: subprocess.run(c, check=False).returncode, commands))
    failed = [j for j, code in zip(todo, codes, strict=True) if code]
    if failed:
        raise SystemExit(f"{len(failed)} run(s) failed: {failed}")


def ceiling(levels: list[float], scale: str, episodes: int = 50) -> list[dict]:
    """The planner's ceiling at each σ (0 and ``levels``): the ladder's row (a), true dynamics
    + the true geodesic, no learned part, at the table's planner budget on the evaluation
    problems. Two planners per σ > 0: the expected cost over noise particles
    (:mod:`~torchrl_jepa.tasks.wall.particles`, the ladder's) and the mean path (the
    deterministic simulator), both executed in the noisy env."""
    from torchrl_jepa.envs.latent import LatentGoalEnv
    from torchrl_jepa.experiment import build_planner
    from torchrl_jepa.planners.mpc import evaluate
    from torchrl_jepa.tasks.wall import oracles, particles

    out = []
    for sigma in [0.0, *levels]:
        job = Job("VF", noise=sigma)
        run = _compose(job, scale)
        task, mean = run.task, (oracles.read_wall_state, oracles.TrueWallDynamics(run.task.action_bound),
                                oracles.STATE_DIM, oracles.GeodesicCost())  # fmt: skip
        planners = {"mean path": mean}
        if sigma > 0:
            planners["expected cost"] = (
                particles.ParticleWallState(),
                particles.NoisyWallDynamics(task.action_bound, sigma),
                particles.particle_state_dim(particles.PARTICLES),
                particles.ParticleCost(oracles.GeodesicCost()),
            )
        for name, (read, dynamics, dim, cost) in planners.items():
            env = LatentGoalEnv(dynamics, cost, latent_dim=dim, action_dim=task.action_dim,
                                action_bound=task.action_bound)  # fmt: skip
            result = evaluate(task, read, build_planner(run, env, run.seed), episodes=episodes,
                              replan_every=run.eval.replan_every, seed=run.eval.seed,
                              chunk=run.eval.chunk)  # fmt: skip
            k = int(result.success.sum())
            out.append({"noise": sigma, "planner": name, "success": k / episodes,
                        "ci95": list(wilson_interval(k, episodes)), "episodes": episodes})  # fmt: skip
            print(f"  sigma {sigma:g}, {name}: success {k / episodes:.2f}")
    return out


def ceiling_of(rows: list[dict] | None, noise: float) -> float | None:
    """Row (a)'s success at σ: the expected-cost planner's where it ran, else the mean path's."""
    at = {r["planner"]: r["success"] for r in rows or [] if r["noise"] == noise}
    return at.get("expected cost", at.get("mean path"))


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


def ladder_commands(records: list[dict]) -> list[list[str]]:
    """``diagnose_planning.py`` on the seed-0 run of each approach at the highest σ (those
    without a ladder)."""
    curves = noise_curves(records)
    top = max((x for c in curves.values() for x in c), default=0.0)
    runs = [r for a in APPROACHES for r in curves[a].get(top, []) if r["seed"] == 0]
    return [
        [sys.executable, str(ROOT / "diagnose_planning.py"), str(r["run_dir"]), "--no-fp32"]
        for r in runs
        if top > 0 and load_ladder(r["run_dir"]) is None
    ]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--stage", choices=STAGES, default="noise")
    parser.add_argument("--scale", default="table", help="the runs' scale (Table 2's budget)")
    parser.add_argument("--noise", type=float, nargs="+", default=[1.0, 2.0], help="σ > 0 (px)")
    parser.add_argument("--door", type=float, default=0.5, help="door_closed p of stage door")
    parser.add_argument("--expectiles", type=float, nargs="+", default=[0.6, 0.9])
    parser.add_argument("--jobs", type=int, default=1, help="runs at a time (one thread each)")
    parser.add_argument("--outputs", type=Path, default=Path("outputs"))
    parser.add_argument("--table-runs", type=Path, default=Path("results/runs"),
                        help="where Table 2's sigma = 0 runs are")  # fmt: skip
    parser.add_argument("--figure", type=Path, default=Path("results/stochastic.png"))
    parser.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    parser.add_argument("--render-only", action="store_true")
    parser.add_argument("extra", nargs="*", help="extra overrides for every run (key=value)")
    args = parser.parse_args(argv)
    if any(s <= 0 for s in args.noise):
        parser.error(f"--noise levels must be > 0 (sigma = 0 is Table 2's cells), got {args.noise}")
    if not 0 < args.door <= 1:
        parser.error(f"--door must be in (0, 1], got {args.door}")
    if any(not 0 < t < 1 for t in args.expectiles):
        parser.error(f"--expectiles must be in (0, 1), got {args.expectiles}")
    roots = [args.outputs, args.table_runs]
    ceiling_file = args.figure.with_name(f"{args.figure.stem}-ceiling.json")
    if not args.render_only:
        records = collect(roots, args.scale)
        if args.stage == "ceiling":
            if not args.dry_run:
                atomic_write_json(ceiling_file, {"rows": ceiling(args.noise, args.scale)})
        elif args.stage == "noise":
            launch(noise_jobs(args.noise, [0]), args)
        elif args.stage == "seeds":
            level = separating_level(records)
            if level is None:
                raise SystemExit(
                    "stage seeds needs stage noise's seed-0 runs and the sigma = 0 cells of all four"
                )
            print(f"the approaches separate most at sigma = {level:g}")
            launch(noise_jobs([level], [1, 2]), args)
        elif args.stage == "door":
            launch(door_jobs(args.door, args.expectiles), args)
        else:
            for command in ladder_commands(records):
                print("  " + " ".join(command[1:]))
                if not args.dry_run:
                    subprocess.run(command, check=True)
    if args.dry_run:
        return
    records = collect(roots, args.scale)
    rows = json.loads(ceiling_file.read_text())["rows"] if ceiling_file.exists() else None
    table = write_markdown(records, args.figure.with_suffix(".md"), args.scale, rows)
    print(f"{len(records)} finished runs -> {plot(records, args.figure, rows)}, {table}")


if __name__ == "__main__":
    main()
