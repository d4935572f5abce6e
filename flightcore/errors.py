"""Typed exceptions shared by every process.

Each subclasses a built-in so callers can catch either the specific or the generic type.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """A scenario file, override or calibration file is invalid; the message names the key."""


class FrameError(ValueError):
    """A rotation, quaternion or frame conversion got invalid input (non-finite, non-unit)."""


class LinkTimeout(TimeoutError):
    """A peer (autopilot, camera, companion) did not answer in time."""


class CameraError(RuntimeError):
    """A camera source could not be opened or stopped delivering frames."""
