"""Map and localization measures with their null baselines (coopsim.eval.map_measures): known answers on
synthetic arrays, and a short earthquake mission whose report.json carries every key, nulls included."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from coopsim.eval.map_measures import (
    MAP_MEASURES,
    contingency,
    cross_kind_share,
    fix_times,
    gps_denied_mask,
    grid_cells,
    heldout_split,
    localization_measures,
    mapped_accuracy,
    partition_scores,
    represented_places,
)
from coopsim.eval.metrics import localization_accuracy, map_quality

ROOT = Path(__file__).resolve().parents[1]

#: three places of 3, 2 and 4 samples, one sample outside every place
PLACES = np.array([0, 0, 0, 1, 1, 2, 2, 2, 2, -1])


# ---------------------------------------------------------------------------------------- the map


def test_perfect_states_score_one_whatever_their_ids() -> None:
    states = np.array([7, 7, 7, 3, 3, 11, 11, 11, 11, 5])  # a relabelling of the places
    s = partition_scores(states, PLACES)
    assert s["n"] == 9
    for key in ("purity", "completeness", "ari", "nmi"):
        assert s[key] == pytest.approx(1.0), key


def test_one_state_purity_is_the_majority_share() -> None:
    s = partition_scores(np.zeros(len(PLACES), dtype=int), PLACES)
    assert s["purity"] == pytest.approx(4 / 9)  # the largest place holds 4 of the 9 samples in places
    assert s["completeness"] == pytest.approx(1.0)
    assert s["ari"] == pytest.approx(0.0) and s["nmi"] == pytest.approx(0.0)


def test_finer_states_are_pure_but_incomplete() -> None:
    # every place split into two states of sizes (2, 1), (1, 1), (2, 2)
    states = np.array([0, 0, 1, 2, 3, 4, 4, 5, 5, 9])
    s = partition_scores(states, PLACES)
    assert s["purity"] == pytest.approx(1.0)
    assert s["completeness"] == pytest.approx((2 + 1 + 2) / 9)
    assert s["ari"] < 1.0


def test_partition_scores_match_map_quality_on_random_labels() -> None:
    rng = np.random.default_rng(3)
    places = rng.integers(-1, 5, 300)
    states = np.where(rng.random(300) < 0.7, places + 10, rng.integers(0, 8, 300))
    s = partition_scores(states, places)
    ari, nmi = map_quality(states, places)
    assert s["ari"] == pytest.approx(ari) and s["nmi"] == pytest.approx(nmi)
    C = contingency(states, places)
    assert C.sum() == int((places >= 0).sum()) == s["n"]
    assert s["purity"] == pytest.approx(C.max(axis=1).sum() / C.sum())


def test_partition_scores_empty_and_bad_input() -> None:
    s = partition_scores([1, 2], [-1, -1])
    assert s["n"] == 0 and all(math.isnan(s[k]) for k in ("purity", "completeness", "ari", "nmi"))
    with pytest.raises(ValueError, match="differ in length"):
        partition_scores([0, 1], [0])
    with pytest.raises(ValueError, match="integer"):
        partition_scores([0.5, 1.0], [0, 1])


def test_cross_kind_share_counts_states_at_places_both_kinds_visited() -> None:
    # place 0 visited by both kinds; place 1 by the ground robot only
    # state 0: 3 ground + 3 air rows at place 0 -> holds both; state 1: 4 ground + 2 air rows at place 0
    # -> counted, holds only the ground kind (2 < k); state 2: 5 ground rows at place 1 -> not counted;
    # state 3: 2 ground rows at place 0 -> too few rows to count
    states = np.array([0] * 6 + [1] * 6 + [2] * 5 + [3] * 2)
    places = np.array([0] * 6 + [0] * 6 + [1] * 5 + [0] * 2)
    air = np.array([0, 0, 0, 1, 1, 1] + [0, 0, 0, 0, 1, 1] + [0] * 5 + [0, 0], dtype=bool)
    share, n = cross_kind_share(states, places, {"atrv_jr": ~air, "blimp": air}, k=3)
    assert n == 2 and share == pytest.approx(0.5)
    # with k = 2 state 1 holds both kinds too, and state 3 (2 rows at place 0) counts
    share, n = cross_kind_share(states, places, {"atrv_jr": ~air, "blimp": air}, k=2)
    assert n == 3 and share == pytest.approx(2 / 3)
    # a co-observation row holds both kinds at once
    both = np.ones(6, dtype=bool)
    share, n = cross_kind_share(np.zeros(6, int), np.zeros(6, int), {"a": both, "b": both})
    assert (share, n) == (1.0, 1)
    # no place both kinds visited: nothing to count
    share, n = cross_kind_share(states, places, {"atrv_jr": np.ones(19, bool), "blimp": np.zeros(19, bool)})
    assert n == 0 and math.isnan(share)
    with pytest.raises(ValueError, match="two kinds"):
        cross_kind_share(states, places, {"atrv_jr": air})


# ------------------------------------------------------------------------------------ localization


def test_mapped_accuracy_is_localization_accuracy_in_sample() -> None:
    rng = np.random.default_rng(5)
    places = rng.integers(-1, 6, 500)
    est = np.where(rng.random(500) < 0.6, places, rng.integers(0, 9, 500))
    assert mapped_accuracy(est, places) == pytest.approx(localization_accuracy(est, places))
    assert mapped_accuracy(np.zeros(10, int), PLACES) == pytest.approx(4 / 9)


def test_a_grid_that_matches_the_places_scores_one() -> None:
    rng = np.random.default_rng(0)
    xy = rng.uniform(0.0, 40.0, (400, 2))
    places = (np.floor(xy[:, 0] / 10) * 4 + np.floor(xy[:, 1] / 10)).astype(int)  # 16 places, 10 m squares
    assert mapped_accuracy(grid_cells(xy, 10.0), places) == pytest.approx(1.0)
    # a 20 m grid merges 2x2 places: each cell scores its largest place's share
    g20 = grid_cells(xy, 20.0)
    expected = sum(np.bincount(places[g20 == c]).max() for c in np.unique(g20)) / len(xy)
    assert mapped_accuracy(g20, places) == pytest.approx(expected) and expected < 0.5
    # the grid's corners sit on the origin: shifted by half a cell it no longer matches
    assert mapped_accuracy(grid_cells(xy, 10.0, origin=(5.0, 5.0)), places) < 0.6
    with pytest.raises(ValueError, match="finite"):
        grid_cells([[0.0, np.nan]], 10.0)


def test_heldout_split_is_per_robot_and_in_order() -> None:
    fit, score = heldout_split(np.array([0, 0, 0, 1, 1, 1, 1]))
    assert fit.tolist() == [True, False, False, True, True, False, False]
    assert (score == ~fit).all()


def test_heldout_undoes_the_in_sample_advantage_of_fine_partitions() -> None:
    # one label per tick: the majority mapping on the same ticks is perfect, held out it knows nothing
    places = np.repeat([0, 1, 2, 3], 25)
    per_tick = np.arange(100)
    assert mapped_accuracy(per_tick, places) == 1.0
    fit, score = heldout_split(np.zeros(100, int))
    assert mapped_accuracy(per_tick, places, fit=fit, score=score) == 0.0
    # on a one-way trip the second half's places are new: a state that found them is unmapped (wrong)
    assert mapped_accuracy(places + 50, places, fit=fit, score=score) == 0.0
    # a method that found the places keeps its score held out when the robot comes back; one state no
    loop = np.tile([0, 1, 2, 3], 25)  # the robot comes back to every place in both halves
    assert mapped_accuracy(loop + 50, loop, fit=fit, score=score) == 1.0
    # one state: mapped to place 0 (13 of the first 50 ticks, a tie with place 1 goes to the lower label)
    assert mapped_accuracy(np.zeros(100, int), loop, fit=fit, score=score) == pytest.approx(
        np.mean(loop[score] == 0)
    )


def test_gps_denied_mask_and_fix_times() -> None:
    t = np.arange(0.0, 10.0, 0.5)
    counts = np.zeros(len(t), int)
    counts[t >= 1.0] = 1
    counts[t >= 2.0] = 2
    counts[t >= 8.0] = 3
    f = fix_times(t, counts)
    assert f.tolist() == [1.0, 2.0, 8.0]
    d = gps_denied_mask(t, f, gap_s=3.0)
    # before the first fix, and from more than 3 s after the fix at 2 s until the fix at 8 s
    assert d.tolist() == [x < 1.0 or 5.0 < x < 8.0 for x in t]
    assert gps_denied_mask([0.0, 100.0], []).all()  # no GPS at all
    with pytest.raises(ValueError):
        fix_times(t, counts[:-1])


def test_localization_measures_nulls_on_the_same_ticks() -> None:
    # a robot drives along x through four 10 m places; its EKF pose drifts 12 m east from t = 300 s
    n = 400
    t = np.linspace(0.0, 600.0, n)
    x = 5.0 + 35.0 * (0.5 - 0.5 * np.cos(2 * np.pi * t / 200.0))  # back and forth, 3 laps
    places = np.floor(x / 10).astype(int)
    ekf = np.c_[x + np.where(t > 300.0, 12.0, 0.0), np.full(n, 5.0)]
    states = places + 100  # the method localizes perfectly
    denied = t > 300.0
    m = localization_measures(states, places, ekf, t, denied=denied)
    assert set(m) <= set(MAP_MEASURES)
    assert m["loc_ticks"] == n
    assert m["localization_accuracy"] == 1.0 and m["localization_accuracy_heldout"] == 1.0
    assert m["loc_null_one_state"] == pytest.approx(np.bincount(places).max() / n)
    assert m["loc_accuracy_gps_denied"] == 1.0 and m["loc_accuracy_gps_denied_after_5min"] == 1.0
    # the drifted grid is wrong where the drift moved the pose to another cell
    assert m["loc_null_grid20_gps_denied"] < 0.8
    assert m["loc_null_grid10"] == pytest.approx(mapped_accuracy(grid_cells(ekf, 10.0), places))
    assert m["loc_gps_denied_ticks"] == int(denied.sum())
    assert m["loc_null_grid20_gps_denied_after_5min"] == m["loc_null_grid20_gps_denied"]
    # GPS-denied ticks unknown: those keys are NaN, the rest unchanged
    u = localization_measures(states, places, ekf, t, denied=None)
    assert math.isnan(u["loc_accuracy_gps_denied"]) and math.isnan(u["loc_gps_denied_ticks"])
    assert u["loc_null_grid20"] == m["loc_null_grid20"]
    with pytest.raises(ValueError, match="differ in length"):
        localization_measures(states, places, ekf[:-1], t)


def test_heldout_scores_only_places_the_first_half_saw() -> None:
    # first half at places 0 and 1, second half back at 0 then on to the new place 2
    places = np.repeat([0, 1, 0, 2], 10)
    xy = np.c_[places * 10.0 + 5.0, np.full(40, 5.0)]
    t = np.arange(40.0)
    m = localization_measures(places + 7, places, xy, t)
    assert m["loc_ticks"] == 40 and m["loc_ticks_heldout"] == 10  # the 10 ticks back at place 0
    assert m["localization_accuracy_heldout"] == 1.0 and m["loc_null_grid10_heldout"] == 1.0
    assert m["loc_null_one_state_heldout"] == 1.0  # first half: place 0 wins the tie, and 0 is scored
    # a one-way trip leaves nothing to score held out
    one_way = np.repeat([0, 1, 2, 3], 10)
    m = localization_measures(one_way, one_way, np.c_[one_way * 10.0 + 5.0, np.full(40, 5.0)], t)
    assert m["loc_ticks_heldout"] == 0 and math.isnan(m["localization_accuracy_heldout"])
    # two robots: each robot's own first half is fitted
    m = localization_measures(
        np.r_[places, places], np.r_[places, places], np.r_[xy, xy], np.r_[t, t], groups=np.repeat([0, 1], 40)
    )
    assert m["loc_ticks_heldout"] == 20


# ------------------------------------------------------------------------------- a real mission


def test_every_measure_is_documented() -> None:
    text = (ROOT / "docs" / "evaluation.md").read_text()
    assert "## Map and localization measures" in text
    missing = [k for k in MAP_MEASURES if f"| `{k}` |" not in text]
    assert not missing, f"not in docs/evaluation.md: {missing}"


@pytest.fixture(scope="module")
def short_mission(tmp_path_factory) -> tuple:
    """A finished 90-s earthquake mission (the run object, kept for the measures' own tests) and its
    report.json, written as ``coopsim run`` writes it."""
    from coopsim.agents.topological import TopologicalConfig
    from coopsim.mission import MissionOptions, _Mission
    from coopsim.mission_report import collect_metrics, write_report
    from coopsim.scenario import load, override
    from coopsim.server.server import _blas_limit

    out = tmp_path_factory.mktemp("map_measures")
    mp = pytest.MonkeyPatch()
    mp.setattr("coopsim.mission.EARLY_MAP_S", 45.0)  # the "places kept" map inside a short run
    opts = MissionOptions(
        seed=0,
        time_limit_s=90.0,
        out_dir=out,
        policy_kwargs={"config": TopologicalConfig(learn_s=8.0)},
    )
    sc = override(load(ROOT / "scenarios" / "earthquake.toml"), {"mission.time_limit_s": 90.0})
    try:
        with _blas_limit(opts.blas_threads):
            run = _Mission(sc, opts)
            run.loop()
            run.close()
            path = write_report(run, collect_metrics(run), out)
    finally:
        mp.undo()
    return run, json.loads(path.read_text())


@pytest.fixture(scope="module")
def short_report(short_mission) -> dict:
    return short_mission[1]


def test_report_json_holds_every_map_measure(short_report) -> None:
    metrics = short_report["metrics"]
    missing = [k for k in MAP_MEASURES if k not in metrics]
    assert not missing, f"report.json lacks {missing}"
    for key in ("map_purity", "map_completeness", "map_ari", "map_nmi"):
        assert metrics[key] is not None and -1.0 <= metrics[key] <= 1.0, key
    assert metrics["loc_ticks"] > 20


def test_places_kept_compares_the_early_and_the_final_map(short_report) -> None:
    m = short_report["metrics"]
    assert m["map_places_early"] >= 1 and 0 <= m["map_places_kept"] <= m["map_places_early"]
    assert m["map_places_kept_share"] == pytest.approx(m["map_places_kept"] / m["map_places_early"])


def test_represented_places_needs_a_majority_state_with_enough_rows() -> None:
    states = np.array([0, 0, 0, 1, 1, 1, 1, 2, 2])
    places = np.array([4, 4, 5, 5, 5, 4, -1, 6, 6])
    assert represented_places(states, places) == {4, 5}  # state 2 holds 2 rows < 3
    assert represented_places(states, places, min_rows=2) == {4, 5, 6}
    # a final map that merged places 4 and 5 into one state keeps only the majority one
    assert represented_places(np.zeros(9, int), places) == {4}


def test_report_json_keeps_the_null_baselines(short_report) -> None:
    """Fails when the nulls are dropped from the report: they must sit beside the accuracy, finite."""
    metrics = short_report["metrics"]
    for key in (
        "localization_accuracy",
        "loc_null_grid10",
        "loc_null_grid20",
        "loc_null_one_state",
        "localization_accuracy_heldout",
        "loc_null_grid10_heldout",
        "loc_null_grid20_heldout",
        "loc_null_one_state_heldout",
    ):
        v = metrics.get(key)
        assert v is not None and math.isfinite(v) and 0.0 <= v <= 1.0, (key, v)
    # one state for everything can never beat the majority mapping of the method on the same ticks
    assert metrics["loc_null_one_state"] <= metrics["localization_accuracy"] + 1e-12


def _direct_map_part(run) -> dict:
    """The map measures computed the plain way (every assignment from scratch: the pooled rows, each
    kind's rows on its own dims, the early rows by the final map), as map_measures did before it
    reused the pooled assignment: the reference of the test below."""
    from coopsim.eval import map_measures as mm
    from coopsim.server.builder import assign_states

    places = [p.polygon for p in run.sc.places]
    srv = run.server
    m = srv.map
    cols = np.array([srv.feature_names.index(n) for n in m.feature_names])
    X, robot, t = [], [], []
    for rows in srv.store.iter_observations():
        X.append(rows.X[:, cols])
        robot += [str(r) for r in rows.robot_ids]
        t.append(rows.times)
    X, robot, t = np.concatenate(X), np.array(robot), np.concatenate(t)
    ok = ~np.isnan(X).all(axis=1)
    X, robot, t = X[ok], robot[ok], t[ok]
    lab = mm._true_places(run, robot, t, places)
    dims = {k: mm._kind_dims(k, list(m.feature_names)) for k in mm.KINDS}
    present = ~np.isnan(X)
    out = {}
    states = assign_states(m, X)[1]
    for key, v in mm.partition_scores(states, lab).items():
        out[f"map_{key}"] = v
    n_redo = 0
    for k in mm.KINDS:
        only = dims[k] & ~np.any([dims[o] for o in mm.KINDS if o != k], axis=0)
        sel = np.array([run.kinds.get(r) == k for r in robot]) | present[:, only].any(axis=1)
        Xk = X[sel].copy()
        Xk[:, ~dims[k]] = np.nan
        okk = ~np.isnan(Xk).all(axis=1)
        n_redo += int((okk & (present[sel] & ~dims[k]).any(axis=1)).sum())
        for key, v in mm.partition_scores(assign_states(m, Xk[okk])[1], lab[sel][okk]).items():
            out[f"map_{key}_{k}"] = v
    early = run.early_map
    sel = t <= run.early_map_t
    Xs = X[sel]
    Xe = np.full((len(Xs), early.n_features), np.nan)
    for j, n in enumerate(early.feature_names):
        if n in m.feature_names:
            Xe[:, j] = Xs[:, list(m.feature_names).index(n)]
    oke = ~np.isnan(Xe).all(axis=1)
    labe = lab[sel][oke]
    before = mm.represented_places(assign_states(early, Xe[oke])[1], labe)
    after = mm.represented_places(assign_states(m, Xs[oke])[1], labe)
    out["map_places_early"], out["map_places_kept"] = len(before), len(before & after)
    return out, n_redo


def test_map_measures_reuse_equals_the_direct_assignments(short_mission, monkeypatch) -> None:
    """map_measures assigns each stored row once where its state cannot differ (a kind's row with no
    dim outside the kind's; the early rows under the final map): every value equals the plain
    computation. The store holds one robot's rows, so a kind's rows never lose a dim and nothing is
    re-assigned; with each kind's first dim taken from it (a dim both kinds observe) every row of the
    kind is re-assigned on the rest, and the values equal the plain computation again."""
    from coopsim.eval import map_measures as mm

    run, _ = short_mission
    real = mm._kind_dims
    for drop in (False, True):
        if drop:

            def fewer(kind, names, _real=real):
                d = _real(kind, names).copy()
                d[np.flatnonzero(d)[0]] = False
                return d

            monkeypatch.setattr(mm, "_kind_dims", fewer)
        ref, n_redo = _direct_map_part(run)
        got = mm.map_measures(run)
        assert (n_redo > 0) == drop, (drop, n_redo)
        compared = [k for k in ref if k in MAP_MEASURES]  # partition_scores' "n" is no measure
        assert len(compared) == 4 + 4 * 2 + 2
        for key in compared:
            v, g = ref[key], got[key]
            assert (math.isnan(v) and math.isnan(g)) or g == v, (drop, key, g, v)
