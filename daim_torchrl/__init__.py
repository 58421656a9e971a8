"""daim-torchrl: DA-IM (Diversity Aligned Island Model, Dixit & Tumer, GECCO 2024) on TorchRL."""

__version__ = "0.1.0"
