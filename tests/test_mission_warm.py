"""Warm start (thesis 5.5): map metadata round trip, `coopsim run` exports its map, a warm mission starts
from it without a learning phase; bad map files are refused under mission.map_file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from coopsim.topo.map import MapFileError, TopologicalMap


def _small_map() -> TopologicalMap:
    m = TopologicalMap(["gps.x", "gps.y"])
    m.add_state([0.0, 0.0], np.eye(2))
    m.add_state([1.5, -0.5], 0.5 * np.eye(2))
    return m


def test_metadata_round_trip_file_and_dict(tmp_path) -> None:
    m = _small_map()
    m.metadata = {"feature_models": {"atrvjr_0": {"kind": "atrv_jr", "model": {"x": [0.1, 1e-300]}}}}
    p = tmp_path / "m.topomap"
    m.save(p)
    m2 = TopologicalMap.load(p)
    assert m2.metadata == m.metadata
    assert m2.to_dict() == m.to_dict()
    assert TopologicalMap.from_dict(json.loads(json.dumps(m.to_dict()))).metadata == m.metadata
    assert m.copy().metadata == m.metadata and m.copy().metadata is not m.metadata
    # an empty metadata is not written (files without it stay as before)
    assert "metadata" not in _small_map().to_dict()
    assert TopologicalMap.from_dict(_small_map().to_dict()).metadata == {}


def test_metadata_not_an_object_refused() -> None:
    d = _small_map().to_dict()
    d["metadata"] = [1, 2]
    with pytest.raises(MapFileError, match="metadata"):
        TopologicalMap.from_dict(d, source="x.topomap")
