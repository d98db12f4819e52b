"""Wire encoding of the server protocol: round trips and refusal of malformed input."""

import base64
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsim.errors import CoopsimError
from coopsim.server import messages as M

NAMES = ("laser.free_mean", "cam.hue.mu1", "gps.x")


def _batch(n=4, seq0=0, robot="atrvjr_0", **kw):
    rng = np.random.default_rng(0)
    feats = rng.normal(size=(n, 3))
    present = np.ones((n, 3), dtype=bool)
    present[:, 1] = False
    return M.make_batch(
        robot,
        "atrv_jr",
        NAMES,
        np.arange(seq0, seq0 + n),
        np.arange(n) * 0.125,
        feats,
        present,
        headings=np.linspace(-1, 1, n),
        **kw,
    )


def _wire(msg) -> dict:
    return json.loads(M.encode(msg))


def test_round_trip_every_message_type():
    sight = M.VictimSighting(time=1.5, position=(3.0, -4.25), robot_id="blimp_0", confidence=0.8)
    msgs = [
        M.Hello("atrvjr_0", "atrv_jr", NAMES),
        M.Welcome("atrvjr_0", M.schema_id(NAMES), 3, 41),
        _batch(victim_sightings=[sight]),
        M.Ack("atrvjr_0", (1, 2, 5)),
        M.MapRequest("blimp_0", 4),
        M.MapUpdate(7, 12.5, {"a": [1.0, None], "arr": np.eye(2)}, {"victims": []}, 99),
        M.Error("shape", "bad", "atrvjr_0", (3,), False),
    ]
    for msg in msgs:
        back = M.decode(M.encode(msg))
        assert type(back) is type(msg)
        assert back == msg


def test_batch_absent_dims_become_nan_and_present_values_kept():
    b = M.decode(M.encode(_batch()))
    assert np.isnan(b.features[:, 1]).all()
    assert np.isfinite(b.features[:, [0, 2]]).all()
    assert b.seqs.dtype == np.int64 and b.present.dtype == np.bool_


def _expect(data: bytes, code: str):
    with pytest.raises(M.MessageError) as ei:
        M.decode(data)
    assert ei.value.code == code, ei.value
    assert isinstance(ei.value, CoopsimError)
    return ei.value


def test_truncated_message():
    data = M.encode(_batch())
    for cut in (1, len(data) // 2, len(data) - 1):
        _expect(data[:cut], "malformed")


def test_foreign_version():
    w = _wire(_batch())
    for v in (M.PROTOCOL_VERSION + 97, 1):  # a future version, and version 1 (batches without positions)
        w["v"] = v
        err = _expect(json.dumps(w).encode(), "version")
        assert str(v) in err.detail and str(M.PROTOCOL_VERSION) in err.detail
    assert M.PROTOCOL_VERSION == 2


def test_positions_round_trip_and_validation():
    pos = np.array([[1.0, 2.0], [np.nan, np.nan], [-3.5, 4.25], [0.0, 0.0]])
    b = M.decode(M.encode(_batch(positions=pos)))
    np.testing.assert_array_equal(b.xy, pos)
    assert b == _batch(positions=pos) and b != _batch()
    assert np.isnan(M.decode(M.encode(_batch())).xy).all()  # no positions given: all unknown
    w = _wire(_batch(positions=pos))
    del w["positions"]
    err = _expect(json.dumps(w).encode(), "malformed")  # the field is required in version 2
    assert "positions" in err.detail
    for bad, code, what in (
        (np.array([[1.0, np.nan], [0, 0], [0, 0], [0, 0]]), "bad_value", "both or neither"),
        (np.array([[1.0, np.inf], [0, 0], [0, 0], [0, 0]]), "non_finite", "inf"),
        (np.zeros((3, 2)), "shape", "(4, 2)"),
        (np.zeros((4, 3)), "shape", "(4, 2)"),
    ):
        w = _wire(_batch())
        w["positions"] = M.encode_array(bad)
        err = _expect(json.dumps(w).encode(), code)
        assert "obs.positions" in err.detail and what in err.detail
        if code == "bad_value":
            assert err.seqs == (0,)
    w = _wire(_batch())
    w["positions"] = M.encode_array(np.zeros((4, 2), dtype=np.int64))
    _expect(json.dumps(w).encode(), "bad_type")


def test_wrong_types():
    w = _wire(M.Hello("atrvjr_0", "atrv_jr", NAMES))
    w["feature_names"] = "laser"
    _expect(json.dumps(w).encode(), "bad_type")
    w = _wire(_batch())
    w["seqs"] = [0, 1, 2, 3]
    _expect(json.dumps(w).encode(), "bad_type")
    w = _wire(_batch())
    w["features"] = M.encode_array(np.zeros((4, 3), dtype=np.int64))
    _expect(json.dumps(w).encode(), "bad_type")


def test_nan_in_present_dimension_names_the_row():
    b = _batch()
    feats = b.features.copy()
    feats[2, 0] = np.nan
    bad = M.make_batch("atrvjr_0", "atrv_jr", NAMES, b.seqs, b.times, feats, b.present, b.headings)
    err = _expect(M.encode(bad), "non_finite")
    assert err.seqs == (2,)


def test_mismatched_shapes():
    w = _wire(_batch())
    w["present"] = M.encode_array(np.ones((4, 2), dtype=bool))
    _expect(json.dumps(w).encode(), "shape")
    w = _wire(_batch())
    w["times"] = M.encode_array(np.zeros(3))
    _expect(json.dumps(w).encode(), "shape")
    w = _wire(_batch())
    dtype, shape, data = w["features"]["__nd__"]
    w["features"]["__nd__"] = [dtype, [4, 4], data]  # claims more data than it carries
    _expect(json.dumps(w).encode(), "shape")


def test_huge_sizes_refused_before_allocation():
    w = _wire(_batch())
    w["features"]["__nd__"][1] = [10**9, 10**3]
    _expect(json.dumps(w).encode(), "too_large")
    with pytest.raises(M.MessageError) as ei:
        M.decode(b" " * (M.MAX_MESSAGE_BYTES + 1))
    assert ei.value.code == "too_large"
    big = _batch(n=M.MAX_BATCH_ROWS + 1)
    _expect(M.encode(big), "too_large")


def test_bad_base64():
    w = _wire(_batch())
    w["features"]["__nd__"][2] = "!!!not base64$$$" * 6
    _expect(json.dumps(w).encode(), "bad_base64")


def test_duplicate_and_out_of_order_seqs_in_a_batch():
    b = _batch()
    w = _wire(b)
    w["seqs"] = M.encode_array(np.array([0, 1, 1, 2]))
    _expect(json.dumps(w).encode(), "duplicate")
    w["seqs"] = M.encode_array(np.array([0, 2, 1, 3]))
    _expect(json.dumps(w).encode(), "out_of_order")
    w = _wire(b)
    w["times"] = M.encode_array(np.array([0.0, 1.0, 0.5, 2.0]))
    _expect(json.dumps(w).encode(), "out_of_order")


def test_other_malformed_inputs():
    _expect(b"", "malformed")
    _expect(b"\xff\xfe\x00", "malformed")
    _expect(b"[1, 2, 3]", "malformed")
    _expect(b'{"type": "obs"}', "malformed")
    _expect(b'{"type": "teleport", "v": 2}', "unknown_type")
    w = _wire(M.Hello("atrvjr_0", "atrv_jr", NAMES))
    w["robot_id"] = "robot/../*"
    _expect(json.dumps(w).encode(), "bad_value")
    w = _wire(M.Hello("atrvjr_0", "atrv_jr", NAMES))
    w["extra"] = 1
    _expect(json.dumps(w).encode(), "malformed")
    w = _wire(M.Hello("atrvjr_0", "atrv_jr", NAMES))
    w["feature_names"] = ["a", "a"]
    _expect(json.dumps(w).encode(), "duplicate")
    _expect(b"[" * 100_000 + b"]" * 100_000, "malformed")
    w = _wire(_batch())
    w["present"] = {"__nd__": ["|b1", [4, 3], base64.b64encode(bytes([7] * 12)).decode()]}
    _expect(json.dumps(w).encode(), "bad_value")


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=300))
def test_decode_never_raises_anything_but_message_error(data):
    try:
        M.decode(data)
    except M.MessageError:
        pass


@settings(max_examples=100, deadline=None)
@given(st.data())
def test_mutated_valid_messages_never_crash_decode(data):
    raw = bytearray(M.encode(_batch(n=3)))
    for _ in range(data.draw(st.integers(1, 5))):
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] = data.draw(st.integers(0, 255))
    try:
        M.decode(bytes(raw))
    except M.MessageError as exc:
        assert exc.code in M.ERROR_CODES
