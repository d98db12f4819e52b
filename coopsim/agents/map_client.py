"""A robot's side of the shared map (thesis 2.1, figure 2.3, 7.2): send observations, receive map
versions, localize on the robot's own marginal view of the newest map.

:class:`MapClient` owns the robot's :class:`~coopsim.server.RobotClient` (hello with the feature dims
of its model, resend of unacked observations) and its :class:`~coopsim.topo.Localizer`. Each
observation goes to the server with the robot's heading and its position estimate (EKF/GPS): the
position is *metadata*, never a state feature — the server uses it only to join the ground robot's
and the blimp's observations of one instant into one co-observation row (docs/mapping.md). The
localizer runs on the dimensions of the map the robot itself produces ("the part of the map it can
understand given its sensors", 7.2), with the robot's own links A^(r).

It also remembers where the robot was (its EKF estimate) while localized in each state: the
"next planned state" heading of the ground navigation (:mod:`coopsim.agents.ground`) and nothing else
uses it — the robot's own memory of its own trajectory, never the map's states.
"""

from __future__ import annotations

import inspect
import logging
from collections.abc import Sequence

import numpy as np

from coopsim.features import FeatureModel
from coopsim.server import RobotClient, VictimSighting
from coopsim.server.transport import ClientEndpoint
from coopsim.topo import LocalizationEstimate, Localizer, LocalizerConfig, TopologicalMap

__all__ = ["MapClient"]

log = logging.getLogger(__name__)


class MapClient:
    """One robot's connection to the mapping server and its localization on the shared map."""

    def __init__(
        self,
        robot: str,
        kind: str,
        endpoint: ClientEndpoint | None,
        localizer: LocalizerConfig,
        clock,
    ) -> None:
        self.robot, self.kind = robot, kind
        self.endpoint = endpoint
        self.localizer_config = localizer
        self._clock = clock
        self.client: RobotClient | None = None
        self.model: FeatureModel | None = None
        self.map: TopologicalMap | None = None
        self.map_version = -1
        self.localizer: Localizer | None = None
        self.estimate: LocalizationEstimate | None = None
        self.n_observations = 0
        self._map_cols: np.ndarray | None = None
        self._pos_sum: dict[int, np.ndarray] = {}
        self._with_position = False
        self.min_kind_rows = 3

    # ------------------------------------------------------------------------------ connection
    def connect(self, model: FeatureModel) -> None:
        """Say hello with the model's dims (no-op without an endpoint: an offline robot)."""
        self.model = model
        if self.endpoint is not None:
            self.client = RobotClient(
                self.endpoint, self.robot, self.kind, model.names, resend_after_s=2.0, clock=self._clock
            )
            self._with_position = "position" in inspect.signature(self.client.add_observation).parameters

    @property
    def connected(self) -> bool:
        return self.client is not None

    def unacked(self) -> int:
        return int(self.client.unacked) if self.client is not None else 0

    def send(
        self,
        t: float,
        x: np.ndarray,
        heading: float,
        position: Sequence[float] | None,
        sightings: Sequence[VictimSighting] = (),
    ) -> None:
        """Queue one standardised observation for the server (resent until acked)."""
        if self.client is None:
            return
        kw = {"heading": float(heading), "sightings": list(sightings)}
        if self._with_position and position is not None:
            kw["position"] = (float(position[0]), float(position[1]))
        self.client.add_observation(t, x, **kw)
        self.n_observations += 1

    # ------------------------------------------------------------------------------------- map
    def step(self, t: float) -> bool:
        """Pump the client; adopt a new map version. Returns True when the map changed."""
        if self.client is None:
            return False
        self.client.step(t)
        if self.client.map_version == self.map_version:
            return False
        m = self.client.map
        if m is None or m.n_states == 0:
            return False
        assert self.model is not None
        self.map, self.map_version = m, self.client.map_version
        pos = {n: k for k, n in enumerate(self.model.names)}
        self._map_cols = np.array([pos.get(n, -1) for n in m.feature_names], dtype=np.intp)
        if not (self._map_cols >= 0).any():
            return True
        view = self.own_view(m)
        if self.localizer is None or tuple(self.localizer.map.feature_names) != tuple(m.feature_names):
            # first map, or the map's feature dims changed (a robot of another kind joined): start afresh
            self.localizer = Localizer(view, self.robot, self.kind, self.localizer_config)
            self.estimate = None
        else:
            self.localizer.on_map_update(view)
        self._pos_sum = {s: v for s, v in self._pos_sum.items() if s in m}
        return True

    def own_view(self, m: TopologicalMap) -> TopologicalMap:
        """The states this robot's kind has observations in (the server's ``visits`` annotation, at
        least ``min_kind_rows``): a state learned from the other kind's rows only has no statistics of
        this robot's dims to recognise it by (the missing-data EM leaves them at their initial values),
        so it takes no part in this robot's localization. The whole map when none is annotated yet."""
        own = [
            sid
            for sid in m.state_ids
            if float((m.state(sid).annotations.get("visits") or {}).get(self.kind, 0)) >= self.min_kind_rows
        ]
        if not own or len(own) == m.n_states:
            return m
        view = m.copy()
        for sid in m.state_ids:
            if sid not in own:
                view.remove_state(sid)
        return view

    @property
    def map_update(self):
        return self.client.map_update if self.client is not None else None

    def map_vector(self, x_robot: np.ndarray) -> np.ndarray:
        """The robot's standardised observation in the current map's feature order (NaN elsewhere)."""
        assert self.map is not None and self._map_cols is not None
        out = np.full(self.map.n_features, np.nan)
        ok = self._map_cols >= 0
        out[ok] = x_robot[self._map_cols[ok]]
        return out

    def localize(self, x: np.ndarray, position: Sequence[float] | None = None) -> None:
        """One localization update with the robot's observation (and remember where it was)."""
        if self.localizer is None or self.map is None:
            return
        self.estimate = self.localizer.update(self.map_vector(x))
        est = self.estimate
        if position is not None and est is not None and not est.lost and est.state_id is not None:
            acc = self._pos_sum.setdefault(int(est.state_id), np.zeros(3))
            acc += (float(position[0]), float(position[1]), 1.0)

    def current_state(self) -> int | None:
        """The localized state id on the current map, or None (lost, no map, or a stale estimate)."""
        est = self.estimate
        if est is None or est.lost or self.map is None or est.state_id not in self.map:
            return None
        return int(est.state_id)

    def remembered_position(self, state_id: int) -> np.ndarray | None:
        """Mean of this robot's own position estimates while localized in ``state_id`` (None if never)."""
        acc = self._pos_sum.get(int(state_id))
        if acc is None or acc[2] < 1:
            return None
        return acc[:2] / acc[2]
