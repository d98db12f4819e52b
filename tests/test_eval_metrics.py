"""Metrics on hand-made inputs with known answers."""

import numpy as np
import pytest

from coopsim.eval.metrics import (
    link_difference,
    localization_accuracy,
    map_quality,
    mean_ci95,
    path_length,
    place_labels,
    score_victims,
)

VICTIMS = np.array([[0.0, 0.0], [20.0, 0.0], [20.0, 3.0]])


def test_five_metre_rule():
    assert score_victims([(1.0, 4.9, 0.0)], VICTIMS).found == (0,)
    assert score_victims([(1.0, 5.1, 0.0)], VICTIMS).n_found == 0
    assert score_victims([(1.0, 5.1, 0.0)], VICTIMS).n_false == 1
    assert score_victims([(1.0, 3.0, 4.0)], VICTIMS).n_found == 1  # exactly 5 m counts


def test_duplicates_not_counted_twice_and_times():
    s = score_victims([(5.0, 0.5, 0.0), (2.0, 0.0, 1.0), (9.0, 1.0, 1.0)], VICTIMS)
    assert s.found == (0,) and s.n_duplicates == 2
    assert s.time_to_first == 2.0 and np.isnan(s.time_to_all)


def test_close_victims_both_found_by_two_reports():
    s = score_victims([(1.0, 20.0, 1.4), (2.0, 20.0, 1.6)], VICTIMS)
    assert set(s.found) == {1, 2}
    assert s.found[0] == 1  # the first report is nearer victim 1 (1.4 m vs 1.6 m)
    full = score_victims([(1.0, 20.0, 1.4), (2.0, 20.0, 1.6), (7.0, 0.0, 0.0)], VICTIMS)
    assert full.n_found == 3 and full.time_to_all == 7.0


def test_bad_reports_rejected():
    with pytest.raises(ValueError):
        score_victims([(0.0, np.nan, 1.0)], VICTIMS)


def test_path_length():
    assert path_length(np.array([[0, 0], [3, 4], [3, 5]])) == pytest.approx(6.0)
    assert path_length(np.zeros((1, 2))) == 0.0


def test_place_labels_and_perfect_map():
    places = [[(0, 0), (10, 0), (10, 10), (0, 10)], [(10, 0), (20, 0), (20, 10), (10, 10)]]
    xy = np.array([[5, 5], [15, 5], [25, 5], [1, 1]])
    labels = place_labels(xy, places)
    assert labels.tolist() == [0, 1, -1, 0]
    ari, nmi = map_quality(np.array([7, 3, 9, 7]), labels)  # renamed but perfect partition
    assert ari == pytest.approx(1.0) and nmi == pytest.approx(1.0)
    ari, _ = map_quality(np.array([1, 1, 2, 2]), np.array([0, 1, 0, 1]))
    assert ari < 0.01


def test_localization_accuracy():
    places = np.array([0, 0, 0, 1, 1, 1])
    assert localization_accuracy(np.array([5, 5, 5, 8, 8, 8]), places) == 1.0
    assert localization_accuracy(np.array([5, 5, 8, 8, 8, 8]), places) == pytest.approx(5 / 6)


def test_link_difference_blocked_for_one_kind():
    ground = np.array([[0.9, 0.0], [0.0, 1.0]])
    air = np.array([[0.6, 0.4], [0.3, 0.7]])
    d = link_difference(ground, air)
    assert d["open_b_blocked_a"] == 2 and d["open_a_blocked_b"] == 0
    with pytest.raises(ValueError):
        link_difference(ground, np.eye(3))


def test_mean_ci95_matches_t_table():
    m, h, n = mean_ci95([1.0, 2.0, 3.0, 4.0])
    # t_{0.975, 3} = 3.182; sd = 1.291; half = 3.182 * 1.291 / 2
    assert (m, n) == (2.5, 4) and h == pytest.approx(3.1824 * 1.29099 / 2, rel=1e-3)
    assert np.isnan(mean_ci95([1.0])[1]) and mean_ci95([])[2] == 0


def test_docs_define_every_metric_and_config_key():
    from pathlib import Path

    from coopsim.eval.config import EvalConfig, Variant
    from coopsim.eval.metrics import METRICS

    text = (Path(__file__).resolve().parents[1] / "docs" / "evaluation.md").read_text()
    for name in METRICS:
        assert f"| `{name}` |" in text, name
    for key in Variant.model_fields:
        assert f"| `{key}` |" in text, key
    for key in EvalConfig.model_fields:
        assert f"{key} =" in text or f"[{key}." in text, key


def test_time_to_kth_victim():
    s = score_victims([(5.0, 0.5, 0.0), (2.0, 20.0, 1.0), (9.0, 20.0, 3.5), (11.0, 50.0, 0.0)], VICTIMS)
    assert s.found == (1, 0, 2) and s.found_times == (2.0, 5.0, 9.0)
    assert s.time_to(1) == 2.0 and s.time_to(2) == 5.0 and s.time_to_all == 9.0
    assert np.isnan(score_victims([(1.0, 0.0, 0.0)], VICTIMS).time_to(2))
    with pytest.raises(ValueError):
        s.time_to(0)
