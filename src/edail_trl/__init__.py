"""EDAIL as TorchRL components."""
