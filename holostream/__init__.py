"""holostream: medical scans to holographic stereogram view sequences, out of core."""

__version__ = "0.1.0"
