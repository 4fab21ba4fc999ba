"""alsl: adaptive lifelong safe learning for tracking control."""

__version__ = "0.1.0"
