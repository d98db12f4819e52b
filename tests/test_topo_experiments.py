"""Thesis 3.4 experiments 1, 2, 4: qualitative findings (accuracy vs noise, (3.53) removes the peaks)."""

from __future__ import annotations

import numpy as np

from coopsim.experiments.localization import (
    VIA_1,
    VIA_4,
    ExperimentConfig,
    boundary_peak_ratio,
    build_map,
    jump_by_phase,
    main,
    run_case,
)


def test_accuracy_falls_with_noise() -> None:
    cfg = ExperimentConfig(seeds=2)
    m = build_map(cfg)
    acc = {
        k: np.mean([run_case(m, VIA_1, k, 14, True, cfg, s)["acc_filtered"] for s in range(2)])
        for k in (1, 2, 4, 8)
    }
    assert acc[1] > 0.8
    assert acc[1] > acc[2] > acc[4] > acc[8]
    assert acc[1] - acc[8] > 0.3


def test_normalisation_removes_window_start_peaks() -> None:
    cfg = ExperimentConfig()
    m = build_map(cfg)
    ratio, phase = {}, {}
    for norm in (False, True):
        runs = [run_case(m, VIA_1, 1, T, norm, cfg, s) for T in (10, 14, 22) for s in range(3)]
        ratio[norm] = np.mean([r["peak_ratio"] for r in runs])
        phase[norm] = np.mean([jump_by_phase(r["posteriors"], 14) for r in runs[3:6]], axis=0)
    assert ratio[False] > 2.5
    assert ratio[True] < 1.3
    # the restart peak sits at the window's first step and decays within a few steps
    assert phase[False][0] > 2.5 * np.median(phase[False])
    assert phase[True][0] < 1.5 * np.median(phase[True])


def test_peak_ratio_statistic() -> None:
    rng = np.random.default_rng(0)
    n, T = 300, 10
    post = np.full((n, 3), 1 / 3) + rng.normal(size=(n, 3)) * 0.01
    post = np.abs(post) / np.abs(post).sum(1, keepdims=True)
    starts = np.arange(0, n, T)
    flat = boundary_peak_ratio(post, starts)
    peaky = post.copy()
    peaky[starts[1:]] = [0.98, 0.01, 0.01]
    assert 0.7 < flat < 1.4
    assert boundary_peak_ratio(peaky, starts) > 5


def test_script_writes_figures(tmp_path, capsys) -> None:
    assert main(["--out", str(tmp_path), "--seeds", "1"]) == 0
    names = {p.name for p in tmp_path.iterdir()}
    for fig in (
        "fig3_08_map_exp1.png",
        "fig3_09.png",
        "fig3_12.png",
        "fig3_13.png",
        "fig3_16.png",
        "fig3_20_map_exp4.png",
        "fig3_21.png",
        "fig3_peaks_by_phase.png",
        "results.json",
    ):
        assert fig in names
    assert "acc filter" in capsys.readouterr().out


def test_experiment4_path_between_states_is_more_ambiguous() -> None:
    cfg = ExperimentConfig()
    m = build_map(cfg)
    amb = {
        name: np.mean([run_case(m, via, 1, 14, True, cfg, s)["ambiguous"] for s in range(3)])
        for name, via in (("exp1", VIA_1), ("exp4", VIA_4))
    }
    assert amb["exp4"] > 1.3 * amb["exp1"]
