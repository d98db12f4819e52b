"""TopologicalMap: ids, marginal mixture likelihoods, links bookkeeping, file round trip and bad files."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
from scipy.stats import multivariate_normal as mvn

from coopsim.errors import CoopsimError
from coopsim.topo import Links, MapError, MapFileError, TopologicalMap, initial_transition_matrix


def _spd(rng: np.random.Generator, d: int) -> np.ndarray:
    B = rng.normal(size=(d, d))
    return B @ B.T + 0.5 * np.eye(d)


def make_map(seed: int = 0, n: int = 5, d: int = 3, mixture: bool = True) -> TopologicalMap:
    rng = np.random.default_rng(seed)
    m = TopologicalMap([f"f{k}" for k in range(d)])
    for i in range(n):
        if mixture and i == n - 1:
            m.add_state(
                rng.normal(size=(2, d)) * 3,
                np.stack([_spd(rng, d), _spd(rng, d)]),
                weights=[0.25, 0.75],
                annotations={"victims": [i], "traversable": True},
            )
        else:
            m.add_state(rng.normal(size=d) * 3, _spd(rng, d), annotations={"name": f"s{i}"})
    links = m.initial_links()
    links.theta[0, 1] = 0.5
    links.theta_count[0, 1] = 3
    links.counts[0, 1] = 2.5
    m.set_links("atrvjr_0", links)
    A = m.initial_links().A.copy()
    A[0, 1] = 0.0
    A /= A.sum(1, keepdims=True)
    m.set_links("kind:atrv_jr", Links.from_A(A))
    return m


def test_ids_stable_and_never_reused() -> None:
    m = make_map(n=4)
    assert m.state_ids == [0, 1, 2, 3]
    m.remove_state(1)
    assert m.state_ids == [0, 2, 3]
    assert m.index_of(2) == 1
    new = m.add_state(np.zeros(3), np.eye(3))
    assert new == 4
    assert m.state_ids == [0, 2, 3, 4]
    with pytest.raises(MapError):
        m.add_state(np.zeros(3), np.eye(3), id=1)
    with pytest.raises(MapError):
        m.state(1)
    assert abs(m.priors().sum() - 1.0) < 1e-12


def test_version_bumps_on_every_change() -> None:
    m = make_map()
    v = m.version
    m.annotate(0, victim=True)
    assert m.version > v
    v = m.version
    m.set_links("blimp_0", m.initial_links())
    assert m.version > v
    v = m.version
    m.update_state(0, means=np.ones(3))
    assert m.version > v
    assert np.allclose(m.state(0).means, 1.0)


def test_log_emission_matches_scipy_marginals() -> None:
    m = make_map(seed=3)
    rng = np.random.default_rng(1)
    X = rng.normal(size=(40, 3)) * 3
    X[rng.random((40, 3)) < 0.3] = np.nan
    X[5] = np.nan
    lb = m.log_emission(X)
    assert lb.shape == (40, 5)
    for t in range(40):
        o = ~np.isnan(X[t])
        for i, s in enumerate(m.states()):
            if not o.any():
                assert lb[t, i] == 0.0
                continue
            p = sum(
                w * mvn(s.means[g, o], s.covariances[g][np.ix_(o, o)]).pdf(X[t, o])
                for g, w in enumerate(s.weights)
            )
            assert lb[t, i] == pytest.approx(np.log(p), abs=1e-9)


def test_log_emission_extreme_is_finite() -> None:
    m = make_map()
    X = np.full((2, 3), 1e4)
    lb = m.log_emission(X)
    assert np.all(np.isfinite(lb)) and np.all(lb < -1e5)


def test_initial_transition_matrix_is_3_4() -> None:
    rng = np.random.default_rng(0)
    mu = rng.normal(size=(6, 2))
    c = 0.7
    A = initial_transition_matrix(mu, c)
    assert np.allclose(A.sum(1), 1.0)
    assert np.allclose(np.diag(A), c)
    d = np.linalg.norm(mu[:, None] - mu[None], axis=-1)
    i, j = 2, 4
    assert A[i, j] == pytest.approx((1 - c) / 4 * (1 - d[i, j] / d[i].sum()))
    # nearer states get more mass
    order = np.argsort(d[0, 1:])
    assert np.all(np.diff(A[0, 1:][order]) <= 1e-15)


def test_links_follow_state_add_and_remove() -> None:
    m = make_map(n=4, mixture=False)
    blocked = m.get_links("kind:atrv_jr").A[0, 1]
    assert blocked == 0.0
    m.add_state(np.zeros(3), np.eye(3))
    for L in m.links.values():
        assert L.A.shape == (5, 5)
        assert np.allclose(L.A.sum(1), 1.0)
        assert np.all(L.A[:, 4] > 0)
    assert m.get_links("kind:atrv_jr").A[0, 1] == 0.0
    assert m.get_links("atrvjr_0").theta[0, 1] == 0.5
    m.remove_state(0)
    for L in m.links.values():
        assert L.A.shape == (4, 4)
        assert np.allclose(L.A.sum(1), 1.0)
    # fall-backs: robot -> kind -> (3.4)
    assert m.get_links("atrvjr_7", kind="atrv_jr") is m.links["kind:atrv_jr"]
    assert np.allclose(m.get_links("blimp_0").A, initial_transition_matrix(m.state_means(), 0.5))


def test_recognisability_prefers_isolated_states() -> None:
    m = TopologicalMap(["x"])
    m.add_state([0.0], [[1.0]])
    m.add_state([0.3], [[1.0]])
    m.add_state([20.0], [[1.0]])
    w = m.recognisability()
    assert w[2] > 0.99 and w[0] < 0.6 and w[1] < 0.6


def test_round_trip_file_and_dict(tmp_path) -> None:
    m = make_map()
    m.remove_state(2)
    p = tmp_path / "m.topomap"
    m.save(p)
    m2 = TopologicalMap.load(p)
    assert m2.to_dict() == m.to_dict()
    assert m2.version == m.version and m2.next_id == m.next_id
    for a, b in zip(m.states(), m2.states(), strict=True):
        assert a.id == b.id
        assert np.array_equal(a.means, b.means) and np.array_equal(a.covariances, b.covariances)
        assert np.array_equal(a.weights, b.weights) and a.prior == b.prior
        assert a.annotations == b.annotations
    for k in m.links:
        assert np.array_equal(m.links[k].A, m2.links[k].A)
        assert np.array_equal(m.links[k].theta, m2.links[k].theta, equal_nan=True)
    m3 = TopologicalMap.from_dict(json.loads(json.dumps(m.to_dict())))
    assert m3.to_dict() == m.to_dict()
    assert m3.add_state(np.zeros(3), np.eye(3)) == m.next_id


# ---- bad files --------------------------------------------------------------------------------------


def _rewrite(src, dst, header_edit=None, member_edit=None, drop=None):
    with zipfile.ZipFile(src) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    if header_edit is not None:
        h = json.loads(members["header.json"])
        header_edit(h)
        members["header.json"] = json.dumps(h).encode()
    if member_edit is not None:
        name, fn = member_edit
        members[name] = fn(members[name])
    with zipfile.ZipFile(dst, "w") as zf:
        for n, b in members.items():
            if n != drop:
                zf.writestr(n, b)


def _flip_byte(b: bytes) -> bytes:
    arr = bytearray(b)
    arr[-3] ^= 0xFF
    return bytes(arr)


def _set(path, value):
    def edit(h):
        obj = h
        for k in path[:-1]:
            obj = obj[k]
        obj[path[-1]] = value

    return edit


def _npy_with(arr: np.ndarray) -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


BAD_CASES = {
    "not_zip": ("text", "not a zip"),
    "truncated": ("truncate", "truncated"),
    "foreign_zip": ("foreign", "no header.json"),
    "wrong_format": (dict(header_edit=_set(["format"], "something.else")), "not a coopsim topological map"),
    "future_version": (dict(header_edit=_set(["format_version"], 99)), "unsupported format_version 99"),
    "missing_field": (dict(header_edit=lambda h: h.pop("next_id")), "missing field 'next_id'"),
    "bad_json": (dict(member_edit=("header.json", lambda b: b[:-5])), "not valid JSON"),
    "checksum": (dict(member_edit=("state_0_means.npy", _flip_byte)), "fails its checksum"),
    "missing_member": (dict(drop="state_0_means.npy"), "is missing"),
    "duplicate_id": (dict(header_edit=lambda h: h["states"][1].update(id=0)), "duplicate state id 0"),
    "id_reuse": (dict(header_edit=_set(["next_id"], 1)), "not below next_id"),
    "links_wrong_size": ("links_size", "has 4 rows but the map has 5"),
    "not_stochastic": ("not_stochastic", "not row-stochastic"),
    "non_spd": ("non_spd", "positive definite"),
    "bad_annotations": (dict(header_edit=lambda h: h["states"][0].update(annotations=[1])), "annotations"),
}


def test_at_least_ten_kinds_of_bad_file() -> None:
    assert len(BAD_CASES) >= 10  # + the missing file below


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_files_refused(tmp_path, case) -> None:
    m = make_map()
    good = tmp_path / "good.topomap"
    m.save(good)
    bad = tmp_path / "bad.topomap"
    how, expected = BAD_CASES[case]
    if how == "text":
        bad.write_text("hello, I am not a map\n")
    elif how == "truncated" or how == "truncate":
        bad.write_bytes(good.read_bytes()[: len(good.read_bytes()) // 2])
    elif how == "foreign":
        with zipfile.ZipFile(bad, "w") as zf:
            zf.writestr("data.csv", "a,b\n1,2\n")
    elif how in ("links_size", "not_stochastic", "non_spd"):
        m2 = make_map()
        m2.save(good)
        if how == "links_size":
            arr = np.eye(4)
            name = "links_0_A.npy"
        elif how == "not_stochastic":
            arr = np.full((5, 5), 0.5)
            name = "links_0_A.npy"
        else:
            arr = -np.eye(3)[None]
            name = "state_0_covariances.npy"
        blob = _npy_with(arr)
        import hashlib

        def edit(h, name=name, blob=blob):
            h["checksums"][name] = hashlib.sha256(blob).hexdigest()

        _rewrite(good, bad, header_edit=edit, member_edit=(name, lambda b: blob))
    else:
        _rewrite(good, bad, **how)
    with pytest.raises(MapFileError) as info:
        TopologicalMap.load(bad)
    assert isinstance(info.value, CoopsimError)
    assert expected in str(info.value), str(info.value)
    assert str(bad) in str(info.value)


def test_missing_file_refused(tmp_path) -> None:
    with pytest.raises(MapFileError, match="no such map file"):
        TopologicalMap.load(tmp_path / "nope.topomap")


def test_bad_input_rejected() -> None:
    m = TopologicalMap(["a", "b"])
    with pytest.raises(MapError):
        m.add_state([0.0, 0.0, 0.0], np.eye(2))
    with pytest.raises(MapError):
        m.add_state([0.0, 0.0], [[1.0, 2.0], [2.0, 1.0]])
    with pytest.raises(MapError):
        m.add_state([[0.0, 0.0], [1.0, 1.0]], np.eye(2), weights=[0.5, 0.6])
    with pytest.raises(MapError):
        m.add_state([0.0, 0.0], np.eye(2), annotations={"x": object()})
    with pytest.raises(MapError):
        TopologicalMap(["a", "a"])
    m.add_state([0.0, 0.0], np.eye(2))
    with pytest.raises(MapError):
        m.log_emission(np.zeros((3, 3)))
    with pytest.raises(MapError):
        m.set_links("r", Links.from_A(np.array([[0.5]])))


def test_unique_rows_is_numpys_unique_of_rows() -> None:
    """The pattern grouping of log_emission and the EM (coopsim.topo.em_core.unique_rows) returns
    np.unique(axis=0)'s rows in its order and its inverse: widths across byte boundaries, one row,
    one column, repeated patterns, random masks."""
    from coopsim.topo.em_core import unique_rows

    rng = np.random.default_rng(11)
    cases = [np.zeros((1, 1), bool), np.ones((3, 1), bool), np.zeros((4, 8), bool), np.ones((2, 9), bool)]
    for _ in range(300):
        n, d = int(rng.integers(1, 200)), int(rng.integers(1, 140))
        pats = rng.random((int(rng.integers(1, 9)), d)) < rng.random()
        cases.append(pats[rng.integers(0, len(pats), n)] if rng.random() < 0.7 else rng.random((n, d)) < 0.5)
    for m in cases:
        u_ref, inv_ref = np.unique(m, axis=0, return_inverse=True)
        u, inv = unique_rows(m)
        assert np.array_equal(u, u_ref) and np.array_equal(inv, inv_ref.reshape(-1)), m.shape
    u, inv = unique_rows(np.zeros((0, 5), bool))
    assert u.shape == (0, 5) and inv.shape == (0,)
    with pytest.raises(ValueError, match="2-D"):
        unique_rows(np.zeros(4, bool))
