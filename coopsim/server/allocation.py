"""Victim allocation among the ground robots, on the mapping server (issue 14, docs/mission.md).

The server is the one place that holds every robot's messages: the victim sightings (with the state
of the map each is annotated on) and every robot's position estimate (the metadata of its
observations, never a state feature). At every map update it assigns the open victims to the ground
robots with the Hungarian method (:func:`coopsim.control.assignment.assign`, costs = straight-line
distance from the robot's latest reported position to the victim) and publishes the result with the
map (``MapUpdate.annotations["allocation"]``). A ground robot then drives only to the victim assigned
to it (:mod:`coopsim.agents.teamwork`).

Why on the server, and why leases. The robots receive a map update at different times (radio loss,
latency, a robot out of range keeps its old version). Were each robot to solve the assignment on its
own copy, or were the server's re-solve free to move a victim from one robot to another, two robots on
two versions could both hold one victim. So every assignment is a **lease** ``[since, until)`` in the
mission's sim time: the robot drops the goal by itself at ``until`` (its own clock), and the server
never gives a victim to another robot before the lease's ``until`` has passed (or the victim was
attended). Since the server's time is the latest observation time it received (never ahead of the
robots'), a robot holding a lease has always dropped it before another one can get the victim, under
any message loss or delay. Each map update re-solves the assignment over all ground robots and all
open victims, where a victim still leased to robot A may go to A only; a pair the re-solve keeps has
its lease renewed (``until = now + lease_s``), at most ``max_hold_s`` after it was first given —
then it expires and the pair is barred for ``bar_s`` (a robot that cannot reach a victim, or that has
given it up, lets another try).

Victims. Sightings (one per 1-m cell on the server) are grouped into victims: in the server's order
(first received first), a sighting within ``victim_radius_m`` of a victim's first sighting is that
victim, else it starts a new one; ids are the order of first sightings and stay stable. A victim is
**attended** — done, never assigned again — once a ground robot's reported position came within
``attend_radius_m`` of any sighting of it (the robots' own "arrived" test is 2.5 m from the sighting
they steer to; the margin covers the estimate's noise).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from coopsim.control.assignment import assign

__all__ = ["AllocationConfig", "Lease", "VictimAllocator"]


@dataclass(frozen=True)
class AllocationConfig:
    """Parameters of the server's victim allocation (see the module docstring).

    victim_radius_m: sightings within this distance of a victim's first sighting are that victim (the
    robots' own ``confirm_radius_m``). attend_radius_m: a ground robot's reported position this close
    to a sighting of a victim attends it. lease_s: an assignment holds this long unless renewed
    (several map periods, so one lost update does not drop a goal). max_hold_s: renewals end this long
    after the pair was first assigned (the ground robot's own goal time-out). bar_s: an expired pair is
    not assigned again for this long. kinds: robot kinds that rescue (take victims).
    """

    victim_radius_m: float = 5.0
    attend_radius_m: float = 3.5
    lease_s: float = 45.0
    max_hold_s: float = 240.0
    bar_s: float = 120.0
    kinds: tuple[str, ...] = ("atrv_jr",)

    def __post_init__(self) -> None:
        for name in ("victim_radius_m", "attend_radius_m", "lease_s", "max_hold_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"allocation.{name} must be a finite number > 0, got {v!r}")
        if not (math.isfinite(self.bar_s) and self.bar_s >= 0):
            raise ValueError(f"allocation.bar_s must be >= 0, got {self.bar_s!r}")


@dataclass
class Lease:
    """Victim ``victim`` assigned to a robot from ``first`` (sim s), renewed at ``since``, held until
    ``until``."""

    victim: int
    first: float
    since: float
    until: float
    superseded: bool = False  # the robot was given another victim since: blocks others, no bar


@dataclass
class _Victim:
    id: int
    x: float
    y: float
    state_id: int | None
    sightings: list[tuple[float, float]] = field(default_factory=list)
    attended_by: str | None = None
    attended_t: float | None = None


class VictimAllocator:
    """The server's allocation state: victims, attendance, leases (see the module docstring)."""

    def __init__(self, config: AllocationConfig | None = None) -> None:
        self.config = config if config is not None else AllocationConfig()
        self.victims: list[_Victim] = []
        self.positions: dict[str, tuple[float, float, float]] = {}  # robot -> (t, x, y), latest
        self.leases: dict[str, list[Lease]] = {}  # robot -> its leases (the newest last)
        self.barred: dict[tuple[str, int], float] = {}  # (robot, victim) -> barred until
        self.n_solves = 0

    # ------------------------------------------------------------------------------ the inputs
    def add_positions(self, rows: Iterable[tuple[str, str, float, tuple[float, float] | None]]) -> None:
        """Robot positions as received: (robot, kind, time, (x, y) or None). Ground kinds only count;
        every position is tested against the victims (attendance), the latest is kept per robot."""
        c = self.config
        for robot, kind, t, pos in rows:
            if kind not in c.kinds or pos is None:
                continue
            x, y = float(pos[0]), float(pos[1])
            if not (math.isfinite(x) and math.isfinite(y)):
                continue
            last = self.positions.get(robot)
            if last is None or t >= last[0]:
                self.positions[robot] = (float(t), x, y)
            for v in self.victims:
                if v.attended_by is None and any(
                    math.hypot(x - sx, y - sy) <= c.attend_radius_m for sx, sy in v.sightings
                ):
                    v.attended_by, v.attended_t = robot, float(t)

    def set_sightings(self, sightings: Sequence[Mapping[str, Any]]) -> None:
        """The server's victim sightings (``annotations["victims"]``: x, y, state_id), in its order."""
        r = self.config.victim_radius_m
        for v in self.victims:
            v.sightings = []
        for s in sightings:
            x, y = float(s["x"]), float(s["y"])
            sid = s.get("state_id")
            near = [v for v in self.victims if math.hypot(x - v.x, y - v.y) <= r]
            if near:
                v = min(near, key=lambda v: (math.hypot(x - v.x, y - v.y), v.id))
            else:
                v = _Victim(len(self.victims), x, y, None)
                self.victims.append(v)
            if not v.sightings:  # the victim's first sighting (this version) names its state
                v.state_id = None if sid is None else int(sid)
            v.sightings.append((x, y))
        # attendance by positions already received (a sighting may arrive after the robot passed)
        for robot, (t, x, y) in sorted(self.positions.items()):
            for v in self.victims:
                if v.attended_by is None and any(
                    math.hypot(x - sx, y - sy) <= self.config.attend_radius_m for sx, sy in v.sightings
                ):
                    v.attended_by, v.attended_t = robot, t

    # ------------------------------------------------------------------------------- the solve
    def update(self, t: float) -> dict[str, Any]:
        """Expire and renew leases, re-solve the assignment at sim time ``t``; returns the
        ``allocation`` annotation of the map update."""
        c, t = self.config, float(t)
        # leases end when their victim is attended or at their until (then the pair is barred)
        for robot, leases in self.leases.items():
            keep = []
            for ls in leases:
                v = self.victims[ls.victim] if ls.victim < len(self.victims) else None
                if v is None or v.attended_by is not None:
                    continue
                if t >= ls.until:
                    if not ls.superseded:
                        self.barred[(robot, ls.victim)] = t + c.bar_s
                    continue
                keep.append(ls)
            self.leases[robot] = keep
        self.barred = {k: u for k, u in self.barred.items() if u > t}
        robots = sorted(self.positions)
        open_v = [v for v in self.victims if v.attended_by is None]
        held = {ls.victim: r for r, ls_ in self.leases.items() for ls in ls_}
        cost = np.full((len(robots), len(open_v)), np.inf)
        for i, r in enumerate(robots):
            _, x, y = self.positions[r]
            for k, v in enumerate(open_v):
                owner = held.get(v.id)
                if owner is not None and owner != r:
                    continue  # leased to another robot: not before its lease ends
                if (r, v.id) in self.barred:
                    continue
                first = next((ls.first for ls in self.leases.get(r, []) if ls.victim == v.id), t)
                if t - first >= c.max_hold_s:
                    continue
                cost[i, k] = math.hypot(x - v.x, y - v.y)
        pick = assign(cost) if cost.size else np.full(len(robots), -1)
        self.n_solves += 1
        assignment: dict[str, dict[str, Any]] = {}
        for i, r in enumerate(robots):
            if pick[i] < 0:
                continue
            v = open_v[int(pick[i])]
            leases = self.leases.setdefault(r, [])
            old = next((ls for ls in leases if ls.victim == v.id), None)
            if old is None:
                old = Lease(v.id, t, t, t + c.lease_s)
            else:
                leases.remove(old)
                old.since, old.until = t, min(t + c.lease_s, old.first + c.max_hold_s)
                old.superseded = False
            for ls in leases:
                ls.superseded = True
            leases.append(old)  # the newest last: the robot's current assignment
            assignment[r] = {
                "victim": v.id,
                "x": v.x,
                "y": v.y,
                "state_id": v.state_id,
                "first": old.first,
                "since": old.since,
                "until": old.until,
            }
        return {
            "time": t,
            "victims": [
                {
                    "id": v.id,
                    "x": v.x,
                    "y": v.y,
                    "state_id": v.state_id,
                    "attended_by": v.attended_by,
                    "attended_t": v.attended_t,
                }
                for v in self.victims
            ],
            "assignment": assignment,
            # the whole state, so that a restarted server resumes it from its last stored map (restore)
            "leases": [
                {
                    "robot": r,
                    "victim": ls.victim,
                    "first": ls.first,
                    "since": ls.since,
                    "until": ls.until,
                    "superseded": ls.superseded,
                }
                for r, ls_ in sorted(self.leases.items())
                for ls in ls_
            ],
            "barred": [{"robot": r, "victim": v, "until": u} for (r, v), u in sorted(self.barred.items())],
        }

    def restore(self, annotation: Mapping[str, Any]) -> None:
        """Resume from the ``allocation`` annotation of the last stored map update (a restarted
        server keeps every lease it gave, so the no-two-holders rule survives the restart)."""
        self.victims = [
            _Victim(
                int(v["id"]),
                float(v["x"]),
                float(v["y"]),
                v.get("state_id"),
                [],
                v.get("attended_by"),
                v.get("attended_t"),
            )
            for v in sorted(annotation.get("victims", []), key=lambda v: int(v["id"]))
        ]
        if [v.id for v in self.victims] != list(range(len(self.victims))):
            raise ValueError("allocation annotation: victim ids must be 0..n-1")
        for v in self.victims:  # the first sighting until the next set_sightings
            v.sightings = [(v.x, v.y)]
        self.leases = {}
        for e in annotation.get("leases", []):
            ls = Lease(
                int(e["victim"]),
                float(e["first"]),
                float(e["since"]),
                float(e["until"]),
                bool(e.get("superseded", False)),
            )
            self.leases.setdefault(str(e["robot"]), []).append(ls)
        self.barred = {
            (str(e["robot"]), int(e["victim"])): float(e["until"]) for e in annotation.get("barred", [])
        }

    def holders(self, t: float) -> dict[int, list[str]]:
        """Victim id -> robots holding a live lease on it at time ``t`` (at most one: the invariant)."""
        out: dict[int, list[str]] = {}
        for r, leases in sorted(self.leases.items()):
            for ls in leases:
                if t < ls.until:
                    out.setdefault(ls.victim, []).append(r)
        return out
