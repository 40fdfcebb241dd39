# Weights & Biases through torchrl.record.loggers; offline by default (no network, no account).
# Use logger.mode=online to sync. A CSV log is always written next to it.
backend: wandb
mode: offline
project: torchrl-jepa
