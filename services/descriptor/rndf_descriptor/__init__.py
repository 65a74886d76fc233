"""rndf-descriptor: the NDF model, its training, and the descriptor service."""

__version__ = "0.1.0"
