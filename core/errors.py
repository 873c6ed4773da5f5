"""Errors the worker reports to the user: each message names the file, frame or setting at fault."""


class AirPlanesError(Exception):
    """Base class: a failure with a message fit to show a user as it is."""


class CaptureError(AirPlanesError):
    """The capture on disk is missing, unreadable or inconsistent."""


class MemoryBudgetError(AirPlanesError):
    """An allocation would exceed the memory budget; the message says how to make it fit."""


class EmptyResultError(AirPlanesError):
    """A stage produced nothing to work on (no keyframes, an empty mesh, no planes)."""


class OutputError(AirPlanesError):
    """The result folder (``--out``) cannot be written: a file, someone else's folder, locked by
    another run, read-only or full."""


class InputError(AirPlanesError):
    """A file given to a command (a result folder, a PLY, a planes document) is unreadable or
    malformed; the message names the file and what is wrong."""
