"""PyBullet world of a scenario: robots (ATRV-Jr, blimp), scenery, movers, victims.

>>> from coopsim.scenario import load
>>> from coopsim.world import World
>>> w = World(load("earthquake"), seed=1)
>>> w.step({"atrvjr_0": [0.5, 0.0, 0.0], "blimp_0": [0.3, 0.0, 0.0]})
>>> w.ground_truth("atrvjr_0")["pose"]
"""

from coopsim.world.specs import (
    ACTION_LAYOUT,
    ACTION_SPECS,
    AGENT_DESCRIPTORS,
    ATRV_JR,
    BLIMP,
    ActionSpec,
    AtrvJrSpec,
    BlimpSpec,
)
from coopsim.world.world import Robot, World

__all__ = [
    "ACTION_LAYOUT",
    "ACTION_SPECS",
    "AGENT_DESCRIPTORS",
    "ATRV_JR",
    "BLIMP",
    "ActionSpec",
    "AtrvJrSpec",
    "BlimpSpec",
    "Robot",
    "World",
]
