"""The stochastic Wall experiment's runs: the jobs it asks (:class:`Job`) and the finished runs
it reads back as flat records (:func:`collect`), grouped into the noise sweep's curves and the
door variant's groups."""

from __future__ import annotations

import re
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from torchrl_jepa.experiment.table.run_files import load_metrics
from torchrl_jepa.metrics import pooled_successes

IQL = ("VF", "VF_quasi")  # the expectile value: optimistic where chance decides
PREDICTION = ("pred_VCReg", "Regressive")  # prediction / regression: no expectile
APPROACHES = (*IQL, *PREDICTION)
DOOR_APPROACHES = ("VF_quasi", "pred_VCReg")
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


def door_runs(records: list[dict]) -> dict[tuple[str, float | None, float], list[dict]]:
    """``{(approach, τ, p): [runs]}`` of the door variant (p > 0, no step noise), ordered by
    approach, then τ (the default first)."""
    groups: dict[tuple[str, float | None, float], list[dict]] = defaultdict(list)
    for r in records:
        if r["door_closed"] > 0 and r["noise"] == 0:
            groups[(r["approach"], r["expectile"], r["door_closed"])].append(r)
    return dict(sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1] or 0)))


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
