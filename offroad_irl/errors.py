"""The one exception type of the learning package."""

from __future__ import annotations

from offroad_irl.planning import PlanningError


class OffroadIrlError(Exception):
    """Bad input, configuration or checkpoint; the message names the file, scene or option."""


__all__ = ["OffroadIrlError", "PlanningError"]
