# no logger (metrics.json and the plots are still written)
backend: none
mode: offline
project: torchrl-jepa
