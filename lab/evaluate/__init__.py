"""The paper's evaluation protocol: geometry, segmentation and planar metrics of a result folder
against a synthetic scene's ground truth. ``python -m lab evaluate PRED_DIR GT_DIR``; see
scene.py for what is compared with what, and each module for its metric's definition."""

from .scene import EvaluationError, evaluate_scene

__all__ = ["EvaluationError", "evaluate_scene"]
