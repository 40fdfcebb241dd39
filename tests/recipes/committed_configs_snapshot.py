"""Writes the fixture of ``test_committed_configs.py``: what the library makes of every committed
run config (``results/**/config.json`` and ``config.full.json``): its identity
(:func:`~torchrl_jepa.experiment.identity.result_config`), and for a ``config.full.json`` the
run's task label, approach, the value loss's γ / τ, the planner's settings and the optimiser's.

It was run on the checkout before the ``train`` group got its blocks (commit f13f851), with that
checkout first on the path; it runs on later checkouts too::

    git archive f13f851 | tar -x -C /tmp/before
    PYTHONPATH=/tmp/before python tests/recipes/committed_configs_snapshot.py . \\
        | gzip -n > tests/recipes/data/committed_configs.before.json.gz
"""

import dataclasses
import json
import sys
from pathlib import Path

from torchrl_jepa.experiment.config import load_config
from torchrl_jepa.experiment.identity import result_config


def snapshot(root: Path) -> dict:
    out = {}
    for path in sorted(root.glob("results/**/config*.json")):
        if path.name not in ("config.json", "config.full.json"):
            continue
        stored = json.loads(path.read_text())
        record = {"identity": result_config(stored)}
        if path.name == "config.full.json":
            run = load_config({**stored, "device": "cpu"})
            record.update(describe(run))
        out[path.relative_to(root).as_posix()] = record
    return out


def describe(run) -> dict:
    """The run's label and the settings it resolves, in either version's config classes."""
    train, distance = run.train, run.approach.value_distance
    if hasattr(train, "value_hyperparameters"):  # before: flat TrainConfig, preset name
        from torchrl_jepa.planners.config import get_config

        value = None if distance is None else train.value_hyperparameters(distance)
        settings = get_config(run.planner.preset, **run.planner.overrides())
    else:
        v = train.loss.value
        value = None if distance is None else {"gamma": v.gamma, "expectile": v.expectile}
        settings = run.planner.settings()
    planner = {k: v for k, v in dataclasses.asdict(settings).items() if k != "name"}
    return {
        "label": run.task.label,
        "approach": run.approach.name,
        "value": value,
        "planner": {"name": run.planner.name, **planner},
        "optim": dataclasses.asdict(train.optimizer_settings(train.steps)),
    }


if __name__ == "__main__":
    json.dump(snapshot(Path(sys.argv[1])), sys.stdout, sort_keys=True, separators=(",", ":"))
