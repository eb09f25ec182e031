"""The words that the learning side's options and configs choose from (light to import)."""

from __future__ import annotations

from collections.abc import Sequence

# kinematic: the paper's planner on the kinematic lattice; wulfmeier: the position-only
# baseline (Wulfmeier et al.) on the holonomic lattice.
MODELS = ("kinematic", "wulfmeier")
DEVICES = ("auto", "cpu", "cuda")
PLANNING_LATTICES = ("dataset", "turning")  # the kinematic model's lattice ([train] lattice)
ENGINES = ("torch", "onnxruntime")  # what runs the network of offroad-irl costmap
# the study's experiments (the paper's Table I) and the cost function each trains, and the
# experiment dataset of the shared test scenes as an online planner sees them
EXPERIMENTS = {"E1": "F_onroad", "E2": "F_avoid-obs", "E3": "F_cross-obs1",
               "E4": "F_cross-obs2"}
ONLINE_TEST = "E2-online"


def check_choice(name: str, value: object, choices: Sequence[str]) -> None:
    """Refuse a config value that is not one of ``choices`` (OffroadIrlError naming both)."""
    if value not in choices:
        from offroad_irl.errors import OffroadIrlError

        raise OffroadIrlError(f"{name} must be one of {', '.join(choices)}, got {value!r}")
