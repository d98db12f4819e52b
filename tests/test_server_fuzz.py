"""Property-based fuzzing (hypothesis) of the decoder and the server with values the wire can carry:
any int64 seqs, any float64 times/features/headings/positions (inf, NaN, 1e308, subnormals), any
masks. Whatever arrives: no exception out of decode (other than MessageError) or handle, an ack only
for what is stored, nothing stored outside the documented bounds, and the next map update works."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from coopsim.server import MappingServer, ServerConfig
from coopsim.server import messages as M

NAMES = ("laser.free_mean", "gps.x", "imu.pitch")
floats = st.floats(allow_nan=True, allow_infinity=True, width=64) | st.sampled_from(
    [0.0, 1e6, -1e6, 1e6 + 1, 1e300, -1e308, 5e-324]
)


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)  # JSON carries no inf/NaN


@st.composite
def batches(draw):
    n = draw(st.integers(1, 12))
    start = draw(st.sampled_from([0, 5, 10**6, 2**62 - 4, 2**63 - 20]) | st.integers(0, 2**63 - 20))
    gaps = draw(st.lists(st.integers(0, 3), min_size=n, max_size=n))
    seqs = [min(start + i + sum(gaps[:i]), 2**63 - 1) for i in range(n)]
    times = np.sort(np.array(draw(st.lists(floats, min_size=n, max_size=n))))
    feats = np.array(draw(st.lists(st.lists(floats, min_size=2, max_size=2), min_size=n, max_size=n)))
    present = np.array(
        draw(st.lists(st.lists(st.booleans(), min_size=2, max_size=2), min_size=n, max_size=n))
    )
    heads = np.array(draw(st.lists(floats, min_size=n, max_size=n)))
    pos = np.array(draw(st.lists(st.lists(floats, min_size=2, max_size=2), min_size=n, max_size=n)))
    sights = [
        M.VictimSighting(t, (x, y), "atrvjr_0", c)
        for t, x, y, c in draw(st.lists(st.tuples(finite, finite, finite, finite), max_size=3))
    ]
    b = M.make_batch(
        "atrvjr_0",
        "atrv_jr",
        NAMES[:2],
        np.array(seqs, dtype=np.int64),
        times,
        feats,
        present,
        heads,
        sights,
        pos,
    )
    return M.encode(b)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(batches(), min_size=1, max_size=4))
def test_server_never_breaks_and_stores_only_bounded_values(datas):
    srv = MappingServer(NAMES, ServerConfig(min_observations=2, map_every=10**6, map_period_s=1e9))
    srv.handle(M.encode(M.Hello("atrvjr_0", "atrv_jr", NAMES[:2])), "atrvjr_0")
    acked: set[int] = set()
    for data in datas:
        try:
            M.decode(data)
        except M.MessageError:
            pass
        for reply in srv.handle(data, "atrvjr_0"):
            msg = M.decode(reply)  # every reply decodes
            if isinstance(msg, M.Ack):
                acked |= set(msg.seqs)
            else:
                assert isinstance(msg, M.Error) and msg.code in M.ERROR_CODES
    stored = set(srv.store.seqs_of("atrvjr_0"))
    assert acked <= stored
    assert all(0 <= s <= M.MAX_SEQ for s in stored)
    rows = srv.store.recent_observations(10_000)
    X = rows.X[:, :2]
    assert np.all(np.isnan(X) | (np.abs(X) <= M.MAX_FEATURE_ABS))
    assert np.all(np.isfinite(rows.times) & (np.abs(rows.times) <= M.MAX_TIME_ABS))
    for _, _t, x, y, c in srv.store.sightings():
        assert abs(x) <= M.MAX_COORD_ABS and abs(y) <= M.MAX_COORD_ABS and 0 <= c <= 1
    if len(rows) >= 2:
        srv.update_map()  # no exception out of the map update on whatever was stored
        assert srv.stats.map_failures == 0
