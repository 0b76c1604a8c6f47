"""Exceptions shared by every dp-hil package; each subclasses a builtin."""

from __future__ import annotations

__all__ = ["ConfigError", "EncodingError"]


class ConfigError(ValueError):
    """A configuration file or object is missing a field, has a wrong type or an impossible value.

    The message names the file (when there is one), the field, what was expected and what was given.
    """


class EncodingError(ValueError):
    """A payload could not be encoded or decoded (truncated, too long, wrong type, non-finite)."""
