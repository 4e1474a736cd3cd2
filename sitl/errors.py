"""Shared exception types for the simulated world."""

from __future__ import annotations


class ConfigError(ValueError):
    """A configuration value is invalid.

    The message names the offending field (e.g. ``camera.hfov_deg``), says what was wrong and
    what to do, so a bad YAML/CLI value fails loudly at construction instead of deep in a run.
    """
