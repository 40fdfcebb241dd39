"""Linear probes of a finished (or interrupted) run's encoder: what its latents carry.

    python recipes/probe_latents.py outputs/wb/pred_VCReg/cpu-seed0 outputs/wb/VF_quasi/cpu-seed0

For each run directory: the run's own settings (``config.full.json``) and the run's last
checkpoint are loaded (as data only; the tool writes nothing, and never generates a dataset), and
the held-out R² of ridge probes from the latents of ``eval.probe_frames`` training frames to the
agent position and (Wall) the layout is printed, as the recipe stores it under ``latent_probe``
in ``metrics.json``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from torchrl_jepa.experiment import latent_probe, make_encode, make_models
from torchrl_jepa.experiment.tools import open_run, read_dataset, tool_errors_exit


def probe_run(run_dir: Path, data_root: Path | None = None) -> dict:
    """The latent probe of the run in ``run_dir`` (on the CPU: the probes are small); reads
    only (the checkpoint as data, the dataset if it exists under the run's ``data.root`` or
    ``data_root``)."""
    run, state = open_run(run_dir, data_root)
    models = make_models(run)
    models.encoder.load_state_dict(state["trainer"]["encoder"])
    encode = make_encode(models.encoder, run.train.bf16)
    return latent_probe(run, encode, read_dataset(run))


@tool_errors_exit
def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("run_dirs", nargs="+", type=Path)
    parser.add_argument(
        "--data-root",
        type=Path,
        default=None,
        help="where the runs' datasets are (default: each run's data.root, from the working dir)",
    )
    args = parser.parse_args(argv)
    for run_dir in args.run_dirs:
        probe = probe_run(run_dir, args.data_root)
        r2 = ", ".join(f"{k[:-3]} {v:.3f}" for k, v in probe.items() if k.endswith("_r2"))
        print(f"{run_dir}: held-out R² from latents ({probe['num_frames']} frames): {r2}")


if __name__ == "__main__":
    main()
