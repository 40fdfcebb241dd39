"""Every committed run config still means what it meant: read through today's config code, each
``results/**/config.json`` / ``config.full.json`` has the identity it had before the ``train``
group got its blocks (keys renamed by :data:`~torchrl_jepa.compat.RENAMED_KEYS`), and each run
the same label, γ / τ, planner settings and optimiser. The fixture was written by
``committed_configs_snapshot.py`` on the checkout before the change (see its docstring)."""

import dataclasses
import gzip
import json
from pathlib import Path

import pytest

from torchrl_jepa import compat
from torchrl_jepa.experiment.config import load_config
from torchrl_jepa.experiment.identity import result_config

ROOT = Path(__file__).resolve().parents[2]
BEFORE = json.loads(
    gzip.open(Path(__file__).parent / "data" / "committed_configs.before.json.gz").read()
)


def _committed() -> set[str]:
    return {
        p.relative_to(ROOT).as_posix()
        for p in ROOT.glob("results/**/config*.json")
        if p.name in ("config.json", "config.full.json")
    }


def test_every_config_of_the_fixture_is_still_committed():
    assert set(BEFORE) <= _committed() and len(BEFORE) > 200


@pytest.mark.parametrize("rel", sorted(_committed() - set(BEFORE)))
def test_a_config_committed_since_reads_through_todays_code(rel):
    """Runs committed after the fixture (e.g. by a queue still on the older code) read as well."""
    stored = json.loads((ROOT / rel).read_text())
    identity = result_config(stored)
    assert identity and all(compat.renamed_key(k) == k for k in identity)
    if rel.endswith("config.full.json"):
        run = load_config({**compat.renamed_keys(stored), "device": "cpu"})
        assert run.approach.name == stored["approach"]["name"]
        assert run.task.name == stored["task"]["name"]
        if "goals" in stored["train"]:  # a flat key of that time, read under its new name
            assert run.train.loss.value.goals == stored["train"]["goals"]


@pytest.mark.parametrize("rel", sorted(BEFORE))
def test_a_committed_config_keeps_its_identity(rel):
    stored = json.loads((ROOT / rel).read_text())
    before = BEFORE[rel]
    assert result_config(stored) == {
        compat.renamed_key(k): v for k, v in before["identity"].items()
    }
    if "label" not in before:
        return
    run = load_config({**compat.renamed_keys(stored), "device": "cpu"})
    value = run.train.loss.value
    planner = run.planner.settings()
    settings = dataclasses.asdict(planner)
    settings.pop("name")
    # a planner field added since the fixture (noise_beta) must read as its default: the same plans
    defaults = {f.name: f.default for f in dataclasses.fields(planner)}
    for added in set(settings) - set(before["planner"]):
        assert settings.pop(added) == defaults[added], added
    assert run.task.label == before["label"] and run.approach.name == before["approach"]
    assert before["value"] == (
        None
        if run.approach.value_distance is None
        else {"gamma": value.gamma, "expectile": value.expectile}
    )
    assert {"name": run.planner.name, **settings} == before["planner"]
    assert dataclasses.asdict(run.train.optimizer_settings(run.train.steps)) == before["optim"]
