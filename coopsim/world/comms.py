"""Communication channel model: range- and line-of-sight-limited radio links, packet loss, latency,
and relaying through the blimp (DESIGN.md §6, appendix A).

Pure logic, no pybullet: line of sight is injected as a callable ``los(p, q) -> bool`` (the world passes
a pybullet ray test; tests pass geometry stubs).

Model
-----
Nodes are the base station (name :data:`BASE`, position ``base_station`` of the scenario's [comms]) and
the robots (names as in the env, e.g. ``atrvjr_0``, ``blimp_0``). Each node has a kind: ``"base"``,
``"ground"`` or ``"air"``. A link a↔b is *up* when

* the distance is at most the range — ``range_air`` if either end is airborne, else ``range_ground``;
* and, when ``line_of_sight`` is set, ``los(p_a, p_b)`` is True.

Quality of an up link: 1 up to ``edge_start``·range, then falling quadratically to 0 at the range.
Each transmission over a link (a *hop*) is lost with probability
``p_hop = 1 − (1 − loss)·quality`` — so ``loss`` is the packet loss of a link well inside its range,
and links near their edge degrade. Each hop adds ``latency_s``.

Routing: a message goes direct when the direct link is up; otherwise through one relay — an airborne
node (the blimp) whose links to both ends are up — choosing the relay with the best end-to-end
delivery probability (ties: the first in name order). A relayed message is lost with probability
1 − (1 − p_hop1)(1 − p_hop2) and arrives after two latencies. With no route the message is lost
("no route"). Relaying only through airborne nodes follows the appendix-A role of the blimp; set
``relay_kinds`` to change it.

Link state and the random loss are decided at send time (one uniform draw per hop from the Generator
given at construction, in call order), so runs are deterministic per seed; delivery happens when the
simulation time reaches send time + latency. :meth:`CommsModel.send` returns whether the message was
queued; a real sender would not know that, so agents must still rely on acknowledgements and resend.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["BASE", "CommsConfig", "CommsModel", "CommsStats", "Delivery", "LineOfSight"]

log = logging.getLogger(__name__)

BASE = "base"
"""Name of the base station node (the mapping server's antenna)."""

LineOfSight = Callable[[np.ndarray, np.ndarray], bool]


@dataclass(frozen=True)
class CommsConfig:
    """The scenario's [comms] table (same field names) plus two model parameters.

    base_station: [x, y, z] (m). range_ground / range_air: link ranges (m), ground-ground and with an
    airborne end. loss: per-hop packet loss well inside the range (0..1). latency_s: one-way latency per
    hop (s). line_of_sight: True = obstacles cut links. edge_start: fraction of the range where the
    link starts to degrade (1 = no degradation). relay_kinds: node kinds that may relay.
    """

    base_station: tuple[float, float, float] = (0.0, 0.0, 0.0)
    range_ground: float = 60.0
    range_air: float = 250.0
    loss: float = 0.02
    latency_s: float = 0.05
    line_of_sight: bool = True
    edge_start: float = 0.8
    relay_kinds: tuple[str, ...] = ("air",)

    def __post_init__(self) -> None:
        bs = tuple(float(v) for v in self.base_station)
        if len(bs) != 3 or not all(math.isfinite(v) for v in bs):
            raise ValueError(f"comms.base_station must be 3 finite numbers, got {self.base_station!r}")
        object.__setattr__(self, "base_station", bs)
        if not (self.range_ground > 0 and self.range_air > 0):
            raise ValueError("comms.range_ground and comms.range_air must be > 0")
        if not 0.0 <= self.loss <= 1.0:
            raise ValueError(f"comms.loss must be in [0, 1], got {self.loss}")
        if not self.latency_s >= 0:
            raise ValueError(f"comms.latency_s must be >= 0, got {self.latency_s}")
        if not 0.0 < self.edge_start <= 1.0:
            raise ValueError(f"comms.edge_start must be in (0, 1], got {self.edge_start}")

    @classmethod
    def from_scenario(cls, comms: Any, **overrides: Any) -> CommsConfig:
        """Build from the scenario's comms section — a pydantic model (attributes) or a plain mapping."""
        names = ("base_station", "range_ground", "range_air", "loss", "latency_s", "line_of_sight")
        if isinstance(comms, Mapping):
            values = {k: comms[k] for k in names if k in comms}
        else:
            values = {k: getattr(comms, k) for k in names if hasattr(comms, k)}
        if "base_station" not in values:
            raise ValueError("comms: base_station is required")
        values.update(overrides)
        return cls(**values)


class Delivery(NamedTuple):
    """A delivered message."""

    dst: str
    payload: Any
    src: str
    t_sent: float
    t_arrival: float
    route: tuple[str, ...]


@dataclass
class CommsStats:
    """Counters. ``lost == lost_no_route + lost_random``; ``sent == queued + lost``."""

    sent: int = 0
    queued: int = 0
    delivered: int = 0
    lost_no_route: int = 0
    lost_random: int = 0
    relayed: int = 0
    per_link: dict[tuple[str, str], int] = field(default_factory=dict)

    @property
    def lost(self) -> int:
        return self.lost_no_route + self.lost_random

    def as_dict(self) -> dict[str, int]:
        return {
            "sent": self.sent,
            "queued": self.queued,
            "delivered": self.delivered,
            "lost": self.lost,
            "lost_no_route": self.lost_no_route,
            "lost_random": self.lost_random,
            "relayed": self.relayed,
        }


class CommsModel:
    """Radio channel between the base station and the robots.

    ``positions`` (passed to every call) maps node names to [x, y, z]; the base station's position is
    taken from the config and need not be given. ``kinds`` maps robot names to ``"ground"``/``"air"``;
    names not in it are ``"air"`` when they start with ``"blimp"``, else ``"ground"``.
    """

    def __init__(
        self,
        config: CommsConfig,
        rng: np.random.Generator,
        los: LineOfSight | None = None,
        kinds: Mapping[str, str] | None = None,
    ) -> None:
        if not isinstance(rng, np.random.Generator):
            raise TypeError("CommsModel needs a numpy.random.Generator")
        self.config = config
        self.rng = rng
        self.los = los
        self.kinds = dict(kinds or {})
        self.stats = CommsStats()
        self._queue: list[tuple[float, int, Delivery]] = []
        self._seq = itertools.count()

    # ------------------------------------------------------------------ links
    def kind(self, name: str) -> str:
        if name == BASE:
            return "base"
        if name in self.kinds:
            return self.kinds[name]
        return "air" if name.startswith("blimp") else "ground"

    def _pos(self, name: str, positions: Mapping[str, ArrayLike]) -> np.ndarray:
        if name == BASE and BASE not in positions:
            return np.asarray(self.config.base_station, dtype=float)
        try:
            p = np.asarray(positions[name], dtype=float).reshape(-1)
        except KeyError:
            raise KeyError(f"comms: no position for node {name!r}") from None
        if p.shape != (3,):
            raise ValueError(f"comms: position of {name!r} must be [x, y, z], got shape {p.shape}")
        return p

    def link_range(self, a: str, b: str) -> float:
        air = self.kind(a) == "air" or self.kind(b) == "air"
        return self.config.range_air if air else self.config.range_ground

    def link_quality(self, a: str, b: str, positions: Mapping[str, ArrayLike]) -> float:
        """Quality in [0, 1] of the link a↔b: 0 when down (out of range or LOS blocked)."""
        if a == b:
            return 1.0
        pa, pb = self._pos(a, positions), self._pos(b, positions)
        rng_max = self.link_range(a, b)
        d = float(np.linalg.norm(pa - pb))
        if d > rng_max:
            return 0.0
        if self.config.line_of_sight and self.los is not None and not self.los(pa, pb):
            return 0.0
        x = d / rng_max
        e = self.config.edge_start
        if x <= e:
            return 1.0
        return max(0.0, 1.0 - ((x - e) / (1.0 - e)) ** 2) if e < 1.0 else 1.0

    def link_up(self, a: str, b: str, positions: Mapping[str, ArrayLike]) -> bool:
        """True when a↔b is in range and (if required) in line of sight."""
        return self.link_quality(a, b, positions) > 0.0

    def hop_loss(self, a: str, b: str, positions: Mapping[str, ArrayLike]) -> float:
        """Probability that one transmission a→b is lost (1 when the link is down)."""
        q = self.link_quality(a, b, positions)
        return 1.0 - (1.0 - self.config.loss) * q

    def route(self, src: str, dst: str, positions: Mapping[str, ArrayLike]) -> tuple[str, ...] | None:
        """The route a message would take now: (src, dst), (src, relay, dst), or None."""
        if self.link_up(src, dst, positions):
            return (src, dst)
        best: tuple[str, ...] | None = None
        best_p = 0.0
        for r in sorted(positions):
            if r in (src, dst) or r == BASE or self.kind(r) not in self.config.relay_kinds:
                continue
            p = (1.0 - self.hop_loss(src, r, positions)) * (1.0 - self.hop_loss(r, dst, positions))
            if p > best_p and self.link_up(src, r, positions) and self.link_up(r, dst, positions):
                best, best_p = (src, r, dst), p
        return best

    # -------------------------------------------------------------- messages
    def send(self, src: str, dst: str, payload: Any, t: float, positions: Mapping[str, ArrayLike]) -> bool:
        """Send ``payload`` from ``src`` to ``dst`` at sim time ``t``. Returns True if it was queued for
        delivery, False if it was lost (no route, or dropped on a hop)."""
        self.stats.sent += 1
        path = self.route(src, dst, positions)
        if path is None:
            self.stats.lost_no_route += 1
            log.debug("comms: %s -> %s lost (no route) at t=%.3f", src, dst, t)
            return False
        # one draw per hop, always, so the random stream does not depend on earlier outcomes
        draws = self.rng.random(len(path) - 1)
        for u, (a, b) in zip(draws, itertools.pairwise(path), strict=True):
            if u < self.hop_loss(a, b, positions):
                self.stats.lost_random += 1
                log.debug("comms: %s -> %s lost on hop %s -> %s at t=%.3f", src, dst, a, b, t)
                return False
        if len(path) > 2:
            self.stats.relayed += 1
        self.stats.queued += 1
        key = (src, dst)
        self.stats.per_link[key] = self.stats.per_link.get(key, 0) + 1
        t_arr = float(t) + self.config.latency_s * (len(path) - 1)
        msg = Delivery(dst, payload, src, float(t), t_arr, path)
        heapq.heappush(self._queue, (t_arr, next(self._seq), msg))
        return True

    def deliver_messages(self, t: float) -> list[Delivery]:
        """Remove and return every message due by sim time ``t``, in arrival order (FIFO on ties)."""
        out: list[Delivery] = []
        while self._queue and self._queue[0][0] <= t + 1e-12:
            out.append(heapq.heappop(self._queue)[2])
        self.stats.delivered += len(out)
        return out

    def deliver(self, t: float) -> list[tuple[str, Any]]:
        """Like :meth:`deliver_messages` but returns just (dst, payload) pairs."""
        return [(m.dst, m.payload) for m in self.deliver_messages(t)]

    @property
    def in_flight(self) -> int:
        """Number of queued, not yet delivered messages."""
        return len(self._queue)
