"""Planar completion of stereo depth: unconfident pixels filled from the planes their colour
segment's confident pixels support, kept where other keyframes agree (docs/METHOD.md, Depth)."""

from .complete import CompletionResult, complete_depths, source_counts
from .params import COMPLETED, NONE, STEREO, CompletionParams

__all__ = ["COMPLETED", "NONE", "STEREO", "CompletionParams", "CompletionResult",
           "complete_depths", "source_counts"]
