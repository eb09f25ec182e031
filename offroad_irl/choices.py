"""The words that the learning side's options and configs choose from (light to import)."""

from __future__ import annotations

# kinematic: the paper's planner on the kinematic lattice; wulfmeier: the position-only
# baseline (Wulfmeier et al.) on the holonomic lattice.
MODELS = ("kinematic", "wulfmeier")
DEVICES = ("auto", "cpu", "cuda")
PLANNING_LATTICES = ("dataset", "turning")  # the kinematic model's lattice ([train] lattice)
