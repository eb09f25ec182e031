"""The exception root of the learning package, and the planner's and training's errors under it."""

from __future__ import annotations


class OffroadIrlError(Exception):
    """Bad input, configuration or checkpoint; the message names the file, scene or option."""


class PlanningError(OffroadIrlError, ValueError):
    """A start that cannot reach its goal, or states outside the grid; names the scene."""


class DivergedError(OffroadIrlError):
    """Training produced NaN or inf costs or loss; names the run, step and learning rate."""


__all__ = ["DivergedError", "OffroadIrlError", "PlanningError"]
