"""Standardizer, PCA/ICA bases and correlation-based feature selection (5.21)-(5.26)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from coopsim.features import (
    ICAProjection,
    PCAProjection,
    SelectionConfig,
    Standardizer,
    SubImageConfig,
    SubImageProjection,
    group_correlation,
    pairwise_correlation,
    select_features,
)
from coopsim.features.synthetic import route_images


# -- standardizer -------------------------------------------------------------------------------------
def test_standardizer_nan_aware_and_flags_zero_spread():
    rng = np.random.default_rng(1)
    x = rng.normal([5.0, -2.0, 0.0, 0.0], [2.0, 0.1, 1.0, 1.0], size=(200, 4))
    x[:, 2] = 7.0  # constant
    x[:, 3] = np.nan  # never observed (e.g. a downward camera on the ground robot)
    x[::3, 0] = np.nan  # missing sometimes
    st = Standardizer.fit(x, ["a", "b", "c", "d"])
    assert st.mean[0] == pytest.approx(np.nanmean(x[:, 0]))
    assert st.scale[0] == pytest.approx(np.nanstd(x[:, 0]))
    assert list(st.zero_spread) == [False, False, True, True] and list(st.unobserved) == [False] * 3 + [True]
    assert st.scale[2] == 1.0 and st.n_obs[0] == np.isfinite(x[:, 0]).sum()
    z = st.transform(x)
    assert np.nanmean(z[:, 0]) == pytest.approx(0.0, abs=1e-12) and np.nanstd(z[:, 1]) == pytest.approx(1.0)
    assert np.array_equal(np.isnan(z), np.isnan(x))  # missing stays missing, nothing becomes NaN
    np.testing.assert_allclose(st.inverse_transform(z), x, equal_nan=True)
    with pytest.raises(ValueError):
        st.transform(np.zeros(3))
    with pytest.raises(ValueError):
        Standardizer.fit(np.array([[np.inf, 1.0]]), ["a", "b"])


def test_standardizer_serialises_exactly_and_refuses_bad_dicts():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(50, 3)) * [1e-3, 1.0, 1e4]
    st = Standardizer.fit(x, ["p.a", "p.b", "q.c"])
    back = Standardizer.from_dict(json.loads(json.dumps(st.to_dict())))
    assert back.names == st.names
    np.testing.assert_array_equal(back.transform(x), st.transform(x))
    d = st.to_dict()
    with pytest.raises(ValueError, match="version"):
        Standardizer.from_dict({**d, "version": 99})
    with pytest.raises(ValueError, match="scale"):
        Standardizer.from_dict({**d, "scale": [1.0, 2.0]})
    with pytest.raises(ValueError, match="mean"):
        Standardizer.from_dict({k: v for k, v in d.items() if k != "mean"})
    sub = st.subset(["q.c", "p.a"])
    np.testing.assert_allclose(sub.transform(x[:, [2, 0]]), st.transform(x)[:, [2, 0]])


# -- correlation ----------------------------------------------------------------------------------------
def test_pairwise_correlation_matches_numpy_and_handles_missing():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(300, 4))
    x[:, 1] += 0.8 * x[:, 0]
    np.testing.assert_allclose(pairwise_correlation(x), np.corrcoef(x.T), atol=1e-10)
    xm = x.copy()
    xm[:100, 0] = np.nan
    xm[250:, 1] = np.nan
    rho = pairwise_correlation(xm)
    both = np.isfinite(xm[:, 0]) & np.isfinite(xm[:, 1])
    assert rho[0, 1] == pytest.approx(np.corrcoef(xm[both, 0], xm[both, 1])[0, 1], abs=1e-10)
    xc = x.copy()
    xc[:, 3] = 1.0
    assert np.all(np.isnan(pairwise_correlation(xc)[3]))  # a constant dim has no correlation


def test_group_correlation_normalised_and_unit_free():
    rng = np.random.default_rng(4)
    a = rng.laplace(size=(400, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    b = a @ q  # invertible re-mixing of a: redundant (figure 5.20)
    c = rng.normal(size=(400, 2))  # independent of a
    x = np.hstack([a, b, c])
    ia, ib, ic = np.arange(3), np.arange(3, 6), np.arange(6, 8)
    rho = pairwise_correlation(x)
    assert group_correlation(rho, ia, ia, "rv") == pytest.approx(1.0)
    assert group_correlation(rho, ia, ib, "rv") > 0.95
    assert group_correlation(rho, ia, ib, "cca") > 0.95
    assert group_correlation(rho, ia, ic, "rv") < 0.05
    x2 = x * np.array([1e3, 1, 1e-3, 1, 1, 1, 1e5, 1])  # change units (m -> mm, ...)
    rho2 = pairwise_correlation(x2)
    for m in ("rv", "mean_abs", "cca"):
        before = group_correlation(rho, ia, ib, m)
        assert group_correlation(rho2, ia, ib, m) == pytest.approx(before, abs=1e-9)


def _groups_data(rng, n=400):
    a = rng.normal(size=(n, 3))
    b = a @ rng.normal(size=(3, 3)) + 0.1 * rng.normal(size=(n, 3))  # redundant with a
    c = rng.normal(size=(n, 2))
    d = np.full((n, 2), 3.0)  # no spread
    e = rng.normal(size=(n, 1))
    x = np.hstack([a, b, c, d, e])
    names = [f"a{i}" for i in range(3)] + ["b0", "b1", "b2", "c0", "c1", "d0", "d1", "e0"]
    groups = {"A": names[:3], "B": names[3:6], "C": names[6:8], "D": names[8:10], "E": names[10:]}
    return x, names, groups


def test_select_keeps_least_correlated_and_drops_no_spread():
    x, names, groups = _groups_data(np.random.default_rng(5))
    res = select_features(x, names, groups, SelectionConfig(lc=3))
    assert res.dropped == {"D": "no spread"}
    assert res.pairs()[0][:2] == ("A", "B") and res.pair("A", "B") > 0.6
    assert res.pairs()[1][2] < 0.1
    assert "C" in res.selected and "E" in res.selected and len(res.selected) == 3
    assert not {"A", "B"} <= set(res.selected)  # never both redundant groups
    assert set(res.selected_dims()) <= set(names) and "d0" not in res.selected_dims()
    np.testing.assert_allclose(res.corr, res.corr.T, equal_nan=True)
    assert "A & B" in res.format_table()


def test_select_with_missing_groups_and_units():
    rng = np.random.default_rng(6)
    x, names, groups = _groups_data(rng)
    x[:, 6:8] *= 1e4  # C in other units: same selection
    x[:200, 0:3] = np.nan  # A seen only by one robot kind half the time
    x = np.hstack([x, np.full((x.shape[0], 1), np.nan)])
    names = names + ["f0"]
    groups["F"] = ["f0"]  # never observed
    res = select_features(x, names, groups, SelectionConfig(lc=3))
    assert res.dropped["F"] == "too few observations" and res.dropped["D"] == "no spread"
    assert res.pair("A", "B") > 0.6 and res.pairs()[1][2] < 0.1
    assert {"C", "E"} <= set(res.selected) and len({"A", "B"} & set(res.selected)) == 1
    with pytest.raises(KeyError):
        select_features(x, names, {"G": ["zz"]})
    with pytest.raises(ValueError):
        select_features(x[:, :3], names, groups)


# -- PCA / ICA (5.21) -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def route():
    images, labels = route_images(np.random.default_rng(7), 120, n_places=5)
    return images, labels


def test_pca_ica_bases_names_shapes_and_errors(route):
    images, _ = route
    cfg = SubImageConfig(k_comp=5, grid=(2, 2), size=(32, 24), random_state=0)
    pca = PCAProjection(cfg)
    with pytest.raises(RuntimeError, match="fit"):
        pca(images[0])
    pca.fit(images[:30])
    assert pca.name == "cam.pca" and len(pca.dim_names) == 20 and pca.dim_names[0] == "cam.pca.s1.c1"
    f = pca.transform_many(images)
    assert f.shape == (120, 20) and np.all(np.isfinite(f))
    v = f.reshape(120, 4, 5).transpose(0, 1, 2).reshape(-1, 5).var(axis=0)
    assert np.all(np.diff(v[:3]) < 0)  # energy condenses in the first components (figure 5.17)
    ica = ICAProjection(cfg, prefix="down_cam").fit(images[:30])
    assert ica.dim_names[-1] == "down_cam.ica.s4.c5"
    with pytest.raises(ValueError):
        SubImageConfig(size=(30, 24), grid=(4, 4))
    with pytest.raises(ValueError):
        PCAProjection(SubImageConfig(k_comp=50)).fit(images[:5])  # 20 sub-images < 50 components
    with pytest.raises(ValueError):
        pca(np.zeros((10, 10)))


def test_pca_ica_deterministic_and_serialisable(route):
    images, _ = route
    cfg = SubImageConfig(k_comp=4, channels="hs", random_state=3)
    a = ICAProjection(cfg).fit(images[:25])
    b = ICAProjection(cfg).fit(images[:25])
    np.testing.assert_array_equal(a(images[50]), b(images[50]))
    back = SubImageProjection.from_dict(json.loads(json.dumps(a.to_dict())))
    np.testing.assert_array_equal(back(images[60]), a(images[60]))
    assert back.name == a.name
    bad = a.to_dict()
    bad["components"] = bad["components"][:2]
    with pytest.raises(ValueError):
        SubImageProjection.from_dict(bad)


def test_table_6_3_pca_and_ica_strongly_correlated():
    """The qualitative finding of table 6.3: PCA & ICA is the most correlated pair of feature types."""
    from coopsim.experiments.feature_selection import THESIS_GROUPS, build_data, run

    data = build_data(n_images=160, seed=11, n_places=6, n_train=30)
    assert tuple(data.groups) == THESIS_GROUPS
    results = run(data, lc=2, methods=("rv", "mean_abs"))
    for res in results.values():
        assert not {"PCA", "ICA"} <= set(res.selected)
    rv = results["rv"]
    assert rv.pairs()[0][:2] == ("PCA", "ICA"), rv.pairs()[:3]
    # the literal (5.25) on correlation coefficients dilutes by D_a*D_b: PCA & ICA only among the top 2
    top2 = [set(p[:2]) for p in results["mean_abs"].pairs()[:2]]
    assert {"PCA", "ICA"} in top2
    assert rv.pair("PCA", "ICA") > 0.85 and rv.pairs()[1][2] < rv.pair("PCA", "ICA") - 0.1
    # as in scenario 1 of table 6.3, the edges are the least correlated with the other types
    edge_pairs = [c for a, b, c in rv.pairs() if "edges" in (a, b)]
    other_pairs = [c for a, b, c in rv.pairs() if "edges" not in (a, b)]
    assert max(edge_pairs) < min(other_pairs)
    assert "edges" in rv.selected


# -- learning phase pipeline / feature model ------------------------------------------------------------
def test_learn_feature_model_round_trip(route):
    from coopsim.features import (
        FeatureModel,
        FreeArea,
        HueHistogram,
        VerticalEdges,
        extractor_from_dict,
        heading_extractor,
        inertial_extractors,
        learn_feature_model,
    )

    images, labels = route
    rng = np.random.default_rng(8)
    angles = np.deg2rad(np.linspace(-90, 90, 61))
    samples = []
    for im, lab in zip(images, labels, strict=True):
        ranges = np.full(61, 2.0 + lab) + rng.normal(0, 0.05, 61)
        samples.append(
            {
                "cam": im,
                "laser": (ranges, angles),
                "imu": np.array([0.0, 0.05 * lab, 1.0]),
                "compass": float(rng.uniform(-np.pi, np.pi)),
            }
        )
    cfg = SubImageConfig(k_comp=3, random_state=0)
    exts = [
        FreeArea(),
        VerticalEdges(),
        HueHistogram(),
        PCAProjection(cfg),
        ICAProjection(cfg),
        *inertial_extractors(),
        heading_extractor(),
    ]
    model, res = learn_feature_model(samples, exts, SelectionConfig(lc=3), max_fit_samples=25)
    assert res.dropped == {"imu.roll": "no spread", "imu.yaw": "no spread"}
    assert not {"cam.pca", "cam.ica"} <= set(res.selected) and len(res.selected) == 3
    assert model.names == tuple(d for e in model.space.extractors for d in e.dim_names)
    z = np.stack([model(s) for s in samples])
    assert np.nanmean(z, axis=0) == pytest.approx(0.0, abs=1e-9)
    back = FeatureModel.from_dict(json.loads(json.dumps(model.to_dict())))
    np.testing.assert_array_equal(back(samples[3]), model(samples[3]))
    assert back.names == model.names
    with pytest.raises(ValueError):
        extractor_from_dict({"type": "Nope"})
    with pytest.raises(ValueError):
        extractor_from_dict(
            {"type": "FreeArea", "prefix": "laser", "source": "laser", "config": {"bogus": 1}}
        )
    with pytest.raises(ValueError):
        FeatureModel.from_dict({"version": 0})


def test_feature_model_reuses_an_image_extractors_output_only_for_the_same_image(route):
    """FeatureModel.__call__ runs an image extractor again only when its input image changed (a robot
    extracts at 2 Hz, its down camera renders at 1 Hz): the vectors equal a model without the memo's
    state, bit for bit, over a stream that repeats images, alters one pixel, and changes shape."""
    from coopsim.features import FeatureModel, FreeArea, HueHistogram, Standardizer
    from coopsim.features.base import FeatureSpace

    class CountingHue(HueHistogram):
        calls = 0

        def _extract(self, raw):
            CountingHue.calls += 1
            return super()._extract(raw)

    images, _ = route
    space = FeatureSpace([CountingHue(), FreeArea()])
    st = Standardizer.fit(np.zeros((2, len(space.names))) + np.arange(2)[:, None], list(space.names))
    model = FeatureModel(space, st)
    angles = np.deg2rad(np.linspace(-90, 90, 61))
    one_pixel = images[1].copy()
    one_pixel[3, 4, 0] ^= 1
    stream = [images[0], images[0], images[1], one_pixel, one_pixel, images[1], images[1][:-1], images[1]]
    got, want = [], []
    for k, im in enumerate(stream):
        raw = {"cam": im.copy(), "laser": (np.full(61, 2.0 + 0.1 * k), angles)}
        got.append(model(raw))
        want.append(FeatureModel(space, st)(raw))  # a fresh model: no memo
    assert CountingHue.calls == len(stream) + 6  # the fresh models: 8; the memo model: 6 distinct inputs
    np.testing.assert_array_equal(np.stack(got), np.stack(want))
    assert not np.array_equal(got[2], got[3])  # one pixel changed: extracted again
