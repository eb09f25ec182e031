"""Data side of the off-road IRL toolkit: bags in, scene datasets out (numpy only, no torch)."""

from __future__ import annotations

__version__ = "0.1.0"

from offroad_data.errors import OffroadDataError

__all__ = ["OffroadDataError", "__version__"]
