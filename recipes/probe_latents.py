"""Linear probes of a finished (or interrupted) run's encoder: what its latents carry.

    python recipes/probe_latents.py outputs/wb/pred_VCReg/cpu-seed0 outputs/wb/VF_quasi/cpu-seed0

For each run directory: the run's own settings (``config.full.json``)
and the run's last checkpoint are loaded, and
the held-out R² of ridge probes from the latents of ``eval.probe_frames`` training frames to the
agent position and (Wall) the layout is printed, as the recipe stores it under ``latent_probe``
in ``metrics.json``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from torchrl_jepa.experiment import latent_probe, make_dataset, make_encode, make_models
from torchrl_jepa.experiment.run import load_run_config


def probe_run(run_dir: Path) -> dict:
    run = load_run_config(
        run_dir, device="cpu"
    )  # the probes are small: the CPU, wherever the run trained
    models = make_models(run)
    state = torch.load(run_dir / "checkpoints" / "last.pt", weights_only=False, map_location="cpu")
    models.encoder.load_state_dict(state["trainer"]["encoder"])
    encode = make_encode(models.encoder, run.train.bf16)
    return latent_probe(run, encode, make_dataset(run, progress=False))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("run_dirs", nargs="+", type=Path)
    args = parser.parse_args(argv)
    for run_dir in args.run_dirs:
        if not (run_dir / "checkpoints" / "last.pt").is_file():
            raise SystemExit(f"{run_dir} has no checkpoints/last.pt")
        probe = probe_run(run_dir)
        r2 = ", ".join(f"{k[:-3]} {v:.3f}" for k, v in probe.items() if k.endswith("_r2"))
        print(f"{run_dir}: held-out R² from latents ({probe['num_frames']} frames): {r2}")


if __name__ == "__main__":
    main()
