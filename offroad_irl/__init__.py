"""Learning side of the toolkit (torch): lattice planning, cost network, MaxEnt trainer."""

from __future__ import annotations

__version__ = "0.1.0"
