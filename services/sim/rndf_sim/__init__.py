"""rndf-sim: procedural objects, the PyBullet world with cameras, and NDF training data."""

__version__ = "0.1.0"
