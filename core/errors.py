"""Errors the worker reports to the user: each message names the file, frame or setting at fault."""


class AirPlanesError(Exception):
    """Base class: a failure with a message fit to show a user as it is."""


class CaptureError(AirPlanesError):
    """The capture on disk is missing, unreadable or inconsistent."""


class MemoryBudgetError(AirPlanesError):
    """An allocation would exceed the memory budget; the message says how to make it fit."""


class EmptyResultError(AirPlanesError):
    """A stage produced nothing to work on (no keyframes, an empty mesh, no planes)."""
