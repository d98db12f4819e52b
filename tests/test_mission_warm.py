"""Warm start (thesis 5.5): map metadata round trip, `coopsim run` exports its map, a warm mission starts
from it without a learning phase; bad map files are refused under mission.map_file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from coopsim.agents.topological import TopologicalConfig, warm_feature_model
from coopsim.mission import MissionError, MissionOptions, run_mission
from coopsim.scenario import load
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


# ---- warm start end to end --------------------------------------------------------------------------

EARTHQUAKE = Path(__file__).resolve().parents[1] / "scenarios" / "earthquake.toml"


@pytest.fixture(scope="module")
def cold_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cold")
    opts = MissionOptions(
        seed=0,
        time_limit_s=25.0,
        out_dir=out,
        radio=False,
        policy_kwargs={"config": TopologicalConfig(learn_s=6.0)},
    )
    return run_mission(EARTHQUAKE, opts), out


def test_cold_run_exports_its_map_with_feature_models(cold_run) -> None:
    res, out = cold_run
    assert res.map_path == out / "map.topomap" and res.map_path.is_file()
    m = TopologicalMap.load(res.map_path)
    assert m.n_states == res.metrics["n_states"] >= 2
    fm = m.metadata["feature_models"]
    assert {e["kind"] for e in fm.values()} == {"atrv_jr", "blimp"}
    sc = load(EARTHQUAKE)
    # the stored model is the robot's appearance model (no GPS dim), with its learned bases: it
    # extracts the map's dims from raw data, and identically after a JSON round trip
    model = warm_feature_model(m, "atrvjr_0", "atrv_jr", sc)
    assert model.names and not any(n.startswith("gps.") for n in model.names)
    assert set(model.names) <= set(m.feature_names)
    rng = np.random.default_rng(0)
    ang = np.linspace(-np.pi / 2, np.pi / 2, 181)
    raw = {
        "laser": (rng.uniform(2, 20, 181), ang),
        "sonar": (rng.uniform(0.5, 5, 17), np.linspace(-np.pi, np.pi, 17)),
        "cam": rng.integers(0, 255, (60, 80, 3), dtype=np.uint8),
        "imu": np.zeros(3),
    }
    z = model(raw)
    assert np.isfinite(z).all()
    again = type(model).from_dict(json.loads(json.dumps(model.to_dict())))
    np.testing.assert_allclose(again(raw), z)


def test_warm_mission_starts_from_the_exported_map(cold_run, tmp_path) -> None:
    res, _ = cold_run
    n = TopologicalMap.load(res.map_path).n_states
    warm = run_mission(
        EARTHQUAKE,
        MissionOptions(
            seed=1,
            time_limit_s=14.0,
            out_dir=tmp_path,
            radio=False,
            overrides={"mission.start": "warm", "mission.map_file": str(res.map_path)},
        ),
    )
    report = json.loads((tmp_path / "report.json").read_text())
    texts = [e["text"] if isinstance(e, dict) else e[2] for e in report["events"]]
    assert any("warm start" in t for t in texts), texts
    assert not any("learning done" in t for t in texts)
    # the first map the mission saw is the loaded one, at once (the cold run needed its learning phase)
    maps = [t for t in texts if t.startswith("map v")]
    assert maps[0] == f"map v0: {n} states"
    # refits on the new run's few observations keep the loaded states (the server's EM buffer is seeded
    # from the map): without that the first refit dropped 10 states to 3
    assert len(maps) >= 2 and all(int(t.split(": ")[1].split()[0]) >= n for t in maps), maps
    assert warm.metrics["observations_stored"] > 0  # robots sent observations from the first seconds


def test_warm_start_bad_map_file_is_a_mission_error(tmp_path) -> None:
    junk = tmp_path / "junk.topomap"
    junk.write_text("not a map")
    opts = MissionOptions(
        time_limit_s=1.0, overrides={"mission.start": "warm", "mission.map_file": str(junk)}
    )
    with pytest.raises(MissionError, match=r"mission\.map_file.*not a coopsim map file"):
        run_mission(EARTHQUAKE, opts)
    foreign = TopologicalMap(["laser.free_mean", "x.unknown"])
    foreign.add_state([0.0, 0.0], np.eye(2))
    foreign.save(tmp_path / "foreign.topomap")
    opts.overrides["mission.map_file"] = str(tmp_path / "foreign.topomap")
    with pytest.raises(MissionError, match=r"mission\.map_file.*x\.unknown"):
        run_mission(EARTHQUAKE, opts)


def test_warm_feature_model_without_metadata() -> None:
    sc = load(EARTHQUAKE)
    gps_only = warm_feature_model(_small_map(), "blimp_0", "blimp", sc)
    assert gps_only.names == ("gps.x", "gps.y")
    m = TopologicalMap(["laser.free_mean"])
    m.add_state([0.0], np.eye(1))
    with pytest.raises(ValueError, match="no feature model"):
        warm_feature_model(m, "atrvjr_0", "atrv_jr", sc)
