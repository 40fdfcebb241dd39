backend: csv
mode: offline
project: torchrl-jepa
