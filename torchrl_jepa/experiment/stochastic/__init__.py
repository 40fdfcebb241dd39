"""The stochastic Wall experiment (issue #41, the paper's conclusion) from finished runs of
``recipes/offline_vf_jepa.py``: its jobs, its records, the hypothesis checked, the report and the
figure. ``recipes/sweep_stochastic.py`` launches the runs and renders::

    from torchrl_jepa.experiment.stochastic import collect, robustness_gaps, write_markdown
    records = collect([Path("outputs"), Path("results/runs")], scale="table")
    robustness_gaps(records)  # [{"noise": 2.0, "iql": "VF", "prediction": "pred_VCReg", ...}]
"""

from torchrl_jepa.experiment.stochastic.corridor import corridor_cross_ratios
from torchrl_jepa.experiment.stochastic.figure import plot
from torchrl_jepa.experiment.stochastic.hypothesis import (
    Z_CRITICAL,
    ceiling_of,
    difference_of_drops_z,
    door_gaps,
    drop_z,
    optimism,
    robustness_gaps,
    separating_level,
)
from torchrl_jepa.experiment.stochastic.markdown import ceiling_share_lines, write_markdown
from torchrl_jepa.experiment.stochastic.records import (
    APPROACHES,
    DOOR_APPROACHES,
    IQL,
    PREDICTION,
    RUN_NAME,
    Job,
    collect,
    door_jobs,
    door_runs,
    noise_curves,
    noise_jobs,
    pooled,
    solvable,
)

__all__ = [
    "APPROACHES",
    "DOOR_APPROACHES",
    "IQL",
    "PREDICTION",
    "RUN_NAME",
    "Z_CRITICAL",
    "Job",
    "ceiling_of",
    "ceiling_share_lines",
    "collect",
    "corridor_cross_ratios",
    "difference_of_drops_z",
    "door_gaps",
    "door_jobs",
    "door_runs",
    "drop_z",
    "noise_curves",
    "noise_jobs",
    "optimism",
    "plot",
    "pooled",
    "robustness_gaps",
    "separating_level",
    "solvable",
    "write_markdown",
]
