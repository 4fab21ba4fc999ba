"""Errors raised by alsl; each subclasses a built-in so callers can catch either."""

__all__ = ["AlslError", "ConfigError", "ArtifactError"]


class AlslError(Exception):
    """Base of every error alsl reports to the user as one clean line."""


class ConfigError(AlslError, ValueError):
    """A composed configuration is invalid (names the dotted key, value and constraint)."""


class ArtifactError(AlslError, ValueError):
    """An artifact is missing, truncated, foreign, of another schema major, or holds bad data."""
