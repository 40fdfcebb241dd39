"""torchrl-jepa: TorchRL components for value-guided JEPA world models."""
