"""docs/protocol.md matches the server: its examples are sent to a server and answered as written, and
its error-code and value-bound tables name what the code has."""

import json
import re
from pathlib import Path

from coopsim.server import MappingServer, ServerConfig
from coopsim.server import messages as M

DOC = (Path(__file__).resolve().parents[1] / "docs" / "protocol.md").read_text()


def _examples():
    block = DOC.split("<!-- examples -->", 1)[1].split("```", 2)[1]
    pairs, send = [], None
    for line in block.splitlines():
        if line.startswith("→ "):
            send = line[2:].strip().encode()
        elif line.startswith("← "):
            kind, _, fields = line[2:].strip().partition(" ")
            pairs.append((send, kind, json.loads(fields) if fields else {}))
    return pairs


def test_documented_examples_get_the_documented_replies():
    srv = MappingServer(("laser.free_mean", "gps.x"), ServerConfig(min_observations=1000))
    pairs = _examples()
    assert len(pairs) >= 9
    for data, kind, fields in pairs:
        replies = srv.handle(data, "atrvjr_0")
        assert replies, data[:80]
        wire = json.loads(replies[0])
        assert wire["type"] == kind, (data[:80], wire)
        for k, v in fields.items():
            assert wire[k] == v, (data[:80], k, wire[k], v)
    # the resent batch was stored once
    assert srv.store.seqs_of("atrvjr_0") == [0, 1]


def test_error_code_table_is_the_code():
    section = DOC.split("Error codes:", 1)[1].split("Versioning:", 1)[0]
    documented = re.findall(r"^\| `([a-z0-9_]+)` \|", section, flags=re.M)
    assert sorted(documented) == sorted(M.ERROR_CODES) and len(set(documented)) == len(documented)
    retry = re.search(r"`retry` \(true for ([^—]+)—", DOC).group(1)
    assert set(re.findall(r"`([a-z_]+)`", retry)) == set(M.RETRY_CODES)


def test_value_bounds_table_names_the_constants():
    for name in ("MAX_SEQ", "MAX_FEATURE_ABS", "MAX_TIME_ABS", "MAX_HEADING_ABS", "MAX_COORD_ABS"):
        assert f"`{name}`" in DOC and hasattr(M, name)
    assert M.MAX_SEQ == 2**62 - 1 and "2⁶² − 1" in DOC
    assert M.MAX_FEATURE_ABS == 1e6 and M.MAX_TIME_ABS == 1e9 and M.MAX_COORD_ABS == 1e7
    assert ServerConfig().seq_window == 10**6 and ServerConfig().max_robots == 256
    assert ServerConfig().max_sightings == 1000 and ServerConfig().sighting_cell_m == 1.0
