"""A ground robot's side of the server's victim allocation (issue 14, docs/mission.md "Large teams").

The mapping server assigns victims to ground robots and publishes the result with each map update
(:mod:`coopsim.server.allocation`, ``MapUpdate.annotations["allocation"]``). A robot reads only that
message: never another robot's state. :class:`SharedAllocation` is the hook of
:class:`~coopsim.agents.ground.GroundNavigation`'s goal selection:

* :meth:`goal` — the victim the newest allocation gives this robot (position, annotated state, id,
  lease end), or None: with an allocation on the map a robot drives to no other victim;
* :meth:`keep` — whether a current victim goal may still be pursued: only while the newest
  allocation names this robot for it and the lease has not ended on the robot's own clock. The robot
  drops it otherwise, *before* the server may give the victim to another robot (the lease rule).

Without an ``allocation`` annotation (a server that does not allocate, ``mission.allocation =
"none"``) both return "no opinion" and the robot picks its goals as before.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["AllocatedVictim", "SharedAllocation"]


class AllocatedVictim:
    """The victim assigned to this robot by one allocation."""

    __slots__ = ("victim_id", "xy", "state_id", "until")

    def __init__(self, victim_id: int, xy: np.ndarray, state_id: int | None, until: float) -> None:
        self.victim_id, self.xy, self.state_id, self.until = victim_id, xy, state_id, until


class SharedAllocation:
    """Reads this robot's assignment off the newest map update (see the module docstring)."""

    def __init__(self, robot: str) -> None:
        self.robot = robot

    @staticmethod
    def table(map_update: Any) -> dict | None:
        """The ``allocation`` annotation of a map update, or None."""
        if map_update is None:
            return None
        a = (map_update.annotations or {}).get("allocation")
        return a if isinstance(a, dict) else None

    def active(self, map_update: Any) -> bool:
        return self.table(map_update) is not None

    def goal(self, map_update: Any, t: float) -> AllocatedVictim | None:
        """This robot's assigned victim at time ``t`` (None: none, or its lease has ended)."""
        a = self.table(map_update)
        if a is None:
            return None
        e = (a.get("assignment") or {}).get(self.robot)
        if not isinstance(e, dict) or not float(t) < float(e["until"]):
            return None
        sid = e.get("state_id")
        return AllocatedVictim(
            int(e["victim"]),
            np.array([float(e["x"]), float(e["y"])]),
            None if sid is None else int(sid),
            float(e["until"]),
        )

    def keep(self, map_update: Any, t: float, victim_id: int | None) -> bool:
        """May the robot go on toward victim ``victim_id`` at time ``t``? (True without an allocation.)"""
        if not self.active(map_update):
            return True
        g = self.goal(map_update, t)
        return g is not None and victim_id is not None and g.victim_id == victim_id
