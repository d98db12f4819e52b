"""The deterministic re-encoding of recordings (coopsim.record_canon; issue 14: "recording size the same
on two runs of the same seed")."""

from __future__ import annotations

import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from coopsim.record import Recorder
from coopsim.record_canon import CanonError, _fix_store_info, canonicalize, content_digest, message_stream

ROBOTS = {"atrvjr_0": "atrv_jr", "blimp_0": "blimp"}
#: the footer's length varies with the order the SDK gives the manifest's columns (0 or 64 bytes seen)
FOOTER_SLACK = 256


def _record(path: Path, canonical: bool = True, steps: int = 40) -> Path:
    rng = np.random.default_rng(5)
    with Recorder(path, robots=ROBOTS, site_size=(40.0, 30.0), canonical=canonical) as rec:
        for k in range(steps):
            rec.set_time(k, 0.125 * k)
            rec.log_pose("atrvjr_0", [0.1 * k, 1.0, 0.2, 0.0, 0.0, 0.05 * k], [0.1 * k + 0.3, 1.0, 0.2, 0.0])
            rec.log_pose("blimp_0", [5.0, 0.2 * k, 12.0, 0.0, 0.0, 0.0])
            rec.log_posterior("atrvjr_0", [1, 2, 3], rng.dirichlet(np.ones(3)))
            rec.log_score(k // 10, 0)
            if k % 8 == 0:
                rec.log_image("blimp_0", "down_camera", rng.integers(0, 255, (24, 32, 3), dtype=np.uint8))
        rec.log_event("victim_reported", "t=1.0s blimp_0 reports a victim at (5.0, 2.0) from its down_camera")
    return path


def _row_ids(path: Path) -> tuple[list[list[bytes]], list[str], int]:
    import rerun.chunk as rc

    r = rc.RrdReader(str(path))
    rows, chunk_ids, n_bp = [], [], 0
    for ch in r.stream(store=r.recordings()[0]).to_chunks():
        rb = ch.to_record_batch()
        rows.append(rb.column(rb.schema.get_field_index("rerun.controls.RowId")).to_pylist())
        chunk_ids.append(ch.id)
    for bp in r.blueprints():
        n_bp += len(r.stream(store=bp).to_chunks())
    return rows, chunk_ids, n_bp


def test_canonical_recording_holds_the_sdk_files_data_in_log_order(tmp_path: Path) -> None:
    """The same calls written by the SDK and re-encoded: the same content (content_digest: every chunk's
    entity, static flag and data columns), still one recording with its id and a blueprint, accepted by
    `rerun rrd verify`; row ids unique, increasing within each chunk (the log order: "last write wins"
    for static rows is kept), chunks in the order of their first rows, chunk ids the canonical sequence."""
    sdk = _record(tmp_path / "sdk.rrd", canonical=False)
    canon = tmp_path / "canon.rrd"
    shutil.copy(sdk, canon)
    canonicalize(canon)
    assert content_digest(canon) == content_digest(sdk)
    assert set(content_digest(canon)) == {"recording:coopsim:coopsim-run", "blueprint:coopsim"}
    chunks, chunk_ids, n_bp = _row_ids(canon)
    assert n_bp > 10  # the default blueprint is there
    rows = [r for c in chunks for r in c]
    assert len(set(rows)) == len(rows) > 100
    assert all(c == sorted(c) for c in chunks)  # big-endian TUIDs: byte order is time order
    firsts = [c[0] for c in chunks if c]
    assert firsts == sorted(firsts)
    assert chunk_ids == sorted(chunk_ids) and len(set(chunk_ids)) == len(chunk_ids)
    # the SDK's ids were replaced; its chunks, in the same row order, hold the same rows
    sdk_chunks = _row_ids(sdk)[0]
    assert not set(rows) & {r for c in sdk_chunks for r in c}
    assert sorted(len(c) for c in sdk_chunks) == sorted(len(c) for c in chunks)
    rerun = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    out = subprocess.run([rerun, "rrd", "verify", str(canon)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr


def test_two_recordings_of_the_same_calls_have_the_same_bytes(tmp_path: Path) -> None:
    """Recorder(canonical=True), the default: the same bytes up to the footer once the blueprint store's
    id is masked; re-encoding a canonical file again changes nothing there. The footer (the SDK's chunk
    manifest) may differ in length: the SDK encodes its 300-odd columns in an order of its own."""
    a = _record(tmp_path / "a.rrd")
    b = _record(tmp_path / "b.rrd")
    assert message_stream(a) == message_stream(b)
    assert a.read_bytes() != b.read_bytes()  # the blueprint store's id (and the footer's manifest order)
    assert abs(a.stat().st_size - b.stat().st_size) <= FOOTER_SLACK
    canonicalize(a)
    assert message_stream(a) == message_stream(b)


def test_unexpected_layout_is_refused_and_the_file_kept(tmp_path: Path) -> None:
    """A stream whose first message is not a SetStoreInfo with a row id, or with no End message, is
    refused (CanonError); a file that is not a recording is left as it was."""
    head = b"RRF2" + bytes(8)
    with pytest.raises(CanonError, match="SetStoreInfo"):
        _fix_store_info(bytearray(head + struct.pack("<QQ", 1, 24) + bytes(24)), b"x")
    with pytest.raises(CanonError, match="End"):
        _fix_store_info(bytearray(head + struct.pack("<QQ", 2, 4) + bytes(4)), b"x")
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(b"not a recording")
    with pytest.raises(Exception):  # noqa: B017 - the SDK's reader error, whatever its class
        canonicalize(bad)
    assert bad.read_bytes() == b"not a recording"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".bad-")]  # no temporary left


@pytest.mark.slow
def test_two_missions_of_one_seed_write_recordings_of_the_same_size(tmp_path: Path) -> None:
    """Two 20-s earthquake missions with seed 0, recorded: same content, the same bytes up to the footer
    with the blueprint store's id masked, sizes apart by at most the footer's slack (before: random ids
    throughout, 223 bytes apart in 2 MB)."""
    from coopsim.mission import MissionOptions, run_mission

    recs = []
    for k in range(2):
        rec = tmp_path / f"run{k}.rrd"
        run_mission(
            "earthquake",
            MissionOptions(
                seed=0, record=rec, overrides={"mission.time_limit_s": 20.0}, stop_when_reached=False
            ),
        )
        recs.append(rec)
    a, b = recs
    assert a.stat().st_size > 100_000
    assert content_digest(a) == content_digest(b)
    assert message_stream(a) == message_stream(b)  # every message, byte for byte
    assert abs(a.stat().st_size - b.stat().st_size) <= FOOTER_SLACK
