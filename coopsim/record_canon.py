"""Deterministic re-encoding of a finished recording (issue 14: "recording size the same on two runs of
the same seed").

rerun 0.41 gives every row and every chunk an id (a TUID: wall-clock nanoseconds and a random
increment), gives the blueprint store a random id, and has no way to seed either. The batcher's flush
order of a few chunks (the camera images, encoded on another thread) also differs between runs. LZ4
then compresses the random bytes to slightly different lengths: two runs of one seed held the same
data but differed by a few hundred bytes in 2 MB.

:func:`canonicalize` rewrites a saved ``.rrd`` so that its bytes depend only on its content:

* every store's chunks are put in the order of their first row id, which is the order in which the
  rows were logged (TUIDs are monotonic within the process: ``RecordingStream.log`` order, which the
  seed fixes);
* row ids are replaced by their rank among the store's row ids (a TUID of time ``base + rank`` and
  increment 0: the order, and with it the "last write wins" of static rows, is kept), chunk ids by
  their position in that order;
* the blueprint's ``log_time`` column (the wall clock when it was logged) is replaced by the rank;
* the stores are written again through the SDK, the blueprint as the default blueprint of a new file
  sink (``rerun.send_chunks`` keeps identified chunks' ids), so the file has one stream with its
  footer (the manifest :class:`rerun.chunk.RrdReader` and the viewer read);
* the 16-byte row id of each ``SetStoreInfo`` message, which the SDK draws when it writes, is
  overwritten in place with one derived from the recording id (same length; outside the footer).

What stays random: the blueprint store's id (``rec_`` + 32 hex digits, drawn by ``new_blueprint``;
it is also in the footer, whose checksum we cannot recompute), the same length in every file; and the
footer's chunk manifest, whose 300-odd columns the SDK encodes in an order of its own (a hash map), so
its length varies by tens of bytes. So two runs of one seed give the same bytes up to the footer
once that id is masked (:func:`message_stream`; ``tests/test_record_canon.py``), and sizes equal but
for the footer. Writing no footer would make
the sizes equal too, but ``rerun rrd verify`` refuses such a file and random access in the viewer
needs the manifest. The blueprint's views and containers get fixed ids at the source
(:func:`coopsim.record.default_blueprint`).

The result is checked before it replaces the original: same stores, and every chunk's entity, static
flag and data columns equal to the original's (:func:`content_digest`); otherwise the original is kept
and :class:`CanonError` is raised.
"""

from __future__ import annotations

import hashlib
import logging
import os
import stat
import struct
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["CanonError", "canonicalize", "content_digest", "message_stream"]

ROW_ID = "rerun.controls.RowId"
LOG_TIME = "log_time"
#: time part of the canonical TUIDs (row ids; chunk ids use the next value): any fixed value works
_ROW_BASE = 0x1800_0000_0000_0000
_CHUNK_BASE = 0x1900_0000_0000_0000
_INFO_BASE = 0x1700_0000_0000_0000
#: RRD stream header: "RRF2", version (4 bytes), options (4 bytes)
_HEADER = 12
#: message header: kind (u64 LE, 1 = SetStoreInfo), length (u64 LE)
_SET_STORE_INFO = 1
_END = 0


class CanonError(RuntimeError):
    """The re-encoded recording would not hold the same data (the original is kept)."""


def _ids(col: Any) -> np.ndarray:
    """(n, 16) uint8 view of a fixed_size_binary[16] row-id column."""
    buf = np.frombuffer(col.buffers()[1], dtype=np.uint8)
    return buf[col.offset * 16 : (col.offset + len(col)) * 16].reshape(-1, 16)


def _tuids(start: int, n: int) -> np.ndarray:
    """n TUIDs (time ``start + k``, increment 0) as (n, 16) uint8, big-endian as rerun stores them."""
    t = (np.uint64(start) + np.arange(n, dtype=np.uint64)).astype(">u8").view(np.uint8).reshape(n, 8)
    return np.concatenate([t, np.zeros((n, 8), dtype=np.uint8)], axis=1)


def _chunk_id(k: int) -> bytes:
    """rerun's text form of a chunk id: ``chunk_`` + time (16 upper-case hex) + increment (lower)."""
    h = _tuids(_CHUNK_BASE + k, 1)[0].tobytes().hex()
    return ("chunk_" + h[:16].upper() + h[16:]).encode()


def _canonical_chunks(reader: Any, store: Any) -> list[Any]:
    """The store's chunks in canonical order with canonical row and chunk ids."""
    import pyarrow as pa
    import rerun.chunk as rc

    batches = [c.to_record_batch() for c in reader.stream(store=store).to_chunks()]
    ids = [_ids(rb.column(rb.schema.get_field_index(ROW_ID))) for rb in batches]
    if not batches:
        return []
    keys = np.concatenate(ids).view("S16").ravel()
    rank = np.empty(len(keys), dtype=np.int64)
    rank[np.argsort(keys, kind="stable")] = np.arange(len(keys))
    new_ids = _tuids(_ROW_BASE, len(keys))[rank]
    starts = np.concatenate([[0], np.cumsum([len(i) for i in ids])])
    # chunks in the order of their first row (the log order); ties (empty chunks) by file order
    first = [int(rank[starts[k] : starts[k + 1]].min()) if len(ids[k]) else -1 for k in range(len(ids))]
    order = sorted(range(len(batches)), key=lambda k: (first[k], k))
    out = []
    for pos, k in enumerate(order):
        rb = batches[k]
        j = rb.schema.get_field_index(ROW_ID)
        n = len(ids[k])
        col = pa.FixedSizeBinaryArray.from_buffers(
            pa.binary(16), n, [None, pa.py_buffer(new_ids[starts[k] : starts[k] + n].tobytes())]
        )
        rb = rb.set_column(j, rb.schema.field(j), col)
        if LOG_TIME in rb.schema.names:  # the wall clock at logging (the blueprint's rows): the rank instead
            t = rb.schema.get_field_index(LOG_TIME)
            ns = pa.array(rank[starts[k] : starts[k] + n].astype(np.int64), type=pa.int64())
            rb = rb.set_column(t, rb.schema.field(t), ns.cast(rb.schema.field(t).type))
        meta = dict(rb.schema.metadata or {})
        meta[b"rerun:id"] = _chunk_id(pos)
        rb = rb.replace_schema_metadata(meta)
        made = rc.Chunk.from_record_batch(rb)  # an identified chunk: its ids are kept
        if len(made) != 1 or made[0].id != _chunk_id(pos).decode():
            raise CanonError(f"chunk {pos} of {store}: the SDK did not keep the given ids")
        out.extend(made)
    return out


def _fix_store_info(data: bytearray, seed: bytes) -> int:
    """Overwrite the row id of every ``SetStoreInfo`` message of the stream in place (walking the
    messages' headers up to the ``End`` message, whose payload is the footer); returns how many."""
    at, n = _HEADER, 0
    while at + 16 <= len(data):
        kind, length = struct.unpack_from("<QQ", data, at)
        if kind == _END:
            break
        if kind == _SET_STORE_INFO:
            p = at + 16
            # LogMsg.SetStoreInfo: field 1 (row_id, 18 bytes): 0x09 <time fixed64> 0x11 <inc fixed64>
            if length < 21 or data[p : p + 3] != b"\x0a\x12\x09" or data[p + 11] != 0x11:
                raise CanonError("unexpected RRD layout: a SetStoreInfo message without a row id")
            t = int.from_bytes(hashlib.sha256(seed + bytes([n])).digest()[:4], "big")
            data[p + 3 : p + 11] = struct.pack("<Q", _INFO_BASE + t)
            data[p + 12 : p + 20] = struct.pack("<Q", 0)
            n += 1
        at += 16 + length
    else:
        raise CanonError("unexpected RRD layout: no End message")
    return n


def content_digest(path: str | Path) -> dict[str, Any]:
    """Per store (kind, application id; the blueprint's recording id is random), the number of chunks
    and a SHA-256 over every chunk's entity, static flag, column names and data columns other than the
    row ids and ``log_time`` (the wall clock), chunks sorted by that content: equal for two files that
    hold the same data, whatever their ids and chunk order."""
    import rerun.chunk as rc

    reader = rc.RrdReader(str(path))
    out: dict[str, Any] = {}
    for store in list(reader.recordings()) + list(reader.blueprints()):
        parts = []
        for ch in reader.stream(store=store).to_chunks():
            rb = ch.to_record_batch()
            rb = rb.drop_columns([c for c in rb.schema.names if c in (ROW_ID, LOG_TIME)])
            h = hashlib.sha256(f"{ch.entity_path}|{ch.is_static}|{'|'.join(rb.schema.names)}|".encode())
            h.update(rb.serialize().to_pybytes())
            parts.append(h.hexdigest())
        key = f"{store.kind}:{store.application_id}" + (
            f":{store.recording_id}" if store.kind == "recording" else ""
        )
        out[key] = {
            "chunks": len(parts),
            "sha256": hashlib.sha256("".join(sorted(parts)).encode()).hexdigest(),
        }
    return out


def canonicalize(path: str | Path) -> None:
    """Rewrite the recording at ``path`` deterministically (module docstring); raises
    :class:`CanonError` (the file left as it was) if the result would differ in content."""
    import rerun as rr
    import rerun.chunk as rc
    import rerun_bindings as bindings
    from rerun.recording_stream import RecordingStream

    path = Path(path)
    reader = rc.RrdReader(str(path))
    recs, bps = list(reader.recordings()), list(reader.blueprints())
    if len(recs) != 1 or len(bps) > 1:
        raise CanonError(f"{path}: expected one recording and at most one blueprint, got {recs + bps}")
    rec = recs[0]
    before = content_digest(path)
    fd, tmp_name = tempfile.mkstemp(suffix=".rrd", dir=path.parent, prefix=f".{path.stem}-")
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        storage = None
        if bps:
            bp = bps[0]
            blue = RecordingStream._from_native(
                bindings.new_blueprint(
                    application_id=bp.application_id,
                    make_default=False,
                    make_thread_default=False,
                    default_enabled=True,
                )
            )
            mem = blue.memory_recording()
            rr.send_chunks(_canonical_chunks(reader, bp), recording=blue)
            blue.flush()
            storage = mem.storage
        out = rr.RecordingStream(rec.application_id, recording_id=rec.recording_id, send_properties=False)
        bindings.save(path=str(tmp), default_blueprint=storage, recording=out.to_native(), write_footer=True)
        rr.send_chunks(_canonical_chunks(reader, rec), recording=out)
        out.flush()
        out.disconnect()
        data = bytearray(tmp.read_bytes())
        _fix_store_info(data, f"recording:{rec.recording_id}".encode())
        tmp.write_bytes(bytes(data))
        after = content_digest(tmp)
        if after != before:
            raise CanonError(f"{path}: the re-encoded recording does not hold the same data")
        os.chmod(tmp, stat.S_IMODE(path.stat().st_mode))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def message_stream(path: str | Path) -> bytes:
    """The file's bytes up to its ``End`` message (the messages, without the footer, whose manifest the
    SDK encodes in an order of its own), with the blueprint store id masked (``rec_0…0``): equal for two
    canonical recordings of one seed."""
    import rerun.chunk as rc

    data = Path(path).read_bytes()
    at = _HEADER
    while at + 16 <= len(data):
        kind, length = struct.unpack_from("<QQ", data, at)
        if kind == _END:
            break
        at += 16 + length
    out = data[:at]
    for bp in rc.RrdReader(str(path)).blueprints():
        sid = bp.recording_id.encode()
        out = out.replace(sid, b"rec_" + b"0" * (len(sid) - 4))
    return out
