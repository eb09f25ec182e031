"""The words that options, config files and datasets choose from, in one light module.

Each is defined here once and imported by the code that acts on it and by the CLI, which
builds its ``--behavior``, ``--labels`` and ``--map`` choices from them without importing the
heavy stages.
"""

from __future__ import annotations

# The ``behavior`` of a scene's demonstration: the expert's own, or one synthesized from it
# (offroad_data.demos.synth); in this order in every listing.
SCENE_BEHAVIORS = ("expert", "avoid", "cross-blocking", "cross-all")
SYNTH_BEHAVIORS = SCENE_BEHAVIORS[1:]
# Where synth takes its obstacle masks: detected in the LiDAR map, or the simulator's truth.
LABEL_SOURCES = ("detected", "truth")
# What a scene's features hold: the map as the vehicle entered the window (an online
# planner's view), or the map of the whole drive.
MAP_MODES = ("online", "full")
# Where build runs its bags: this machine (one process, or --jobs N of them), or Ray tasks
# (offroad_data.dataset.rayexec).
EXECUTORS = ("local", "ray")
