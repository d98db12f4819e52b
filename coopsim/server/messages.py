"""Messages between robots and the mapping server, and their wire encoding.

Every message is a frozen dataclass with a ``version`` field (:data:`PROTOCOL_VERSION`). On the wire a
message is one UTF-8 JSON object ``{"type": ..., "v": ..., <fields>}``; numpy arrays are embedded as
``{"__nd__": [dtype, shape, base64(raw little-endian bytes)]}``. :func:`encode` turns a message into
bytes; :func:`decode` turns bytes back into a message and validates everything (size, JSON, version,
type, every field's type, array dtypes and shapes, finite values where required, ordering inside a
batch). Anything wrong raises :class:`MessageError`, whose ``code`` is one of :data:`ERROR_CODES`.
See ``docs/protocol.md``.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from coopsim.errors import CoopsimError

#: 2: ObservationBatch carries ``positions`` (the robot's own (x, y) estimate, metadata for co-observations)
PROTOCOL_VERSION = 2

#: hard limits checked by :func:`decode` before anything is allocated
MAX_MESSAGE_BYTES = 64 * 1024 * 1024
MAX_BATCH_ROWS = 10_000
MAX_FEATURES = 4096
MAX_SIGHTINGS = 1000
MAX_ARRAY_ELEMENTS = 20_000_000
MAX_STRING = 256
#: value bounds checked by :func:`decode` (before any ack): numbers a robot may send are numbers the
#: server can store and fit. Seqs fit SQLite's signed 64-bit INTEGER with room to add to them;
#: features are standardised (O(1)), so a magnitude beyond MAX_FEATURE_ABS is a broken or hostile
#: sender, and its square (the EM's second moments) stays far from float64 overflow.
MAX_SEQ = 2**62 - 1
MAX_FEATURE_ABS = 1e6
MAX_TIME_ABS = 1e9
MAX_COORD_ABS = 1e7
MAX_HEADING_ABS = 1e3

#: robot ids and kinds are used in transport addresses (zenoh key expressions): keep them plain
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")

ERROR_CODES = (
    "malformed",  # not JSON / not an object / missing or extra field
    "too_large",  # over a size limit
    "version",  # foreign protocol version
    "unknown_type",  # unknown message type
    "bad_type",  # a field has the wrong type
    "bad_value",  # a field has a value out of range (bad name, negative seq, ...)
    "bad_base64",  # array payload is not valid base64
    "shape",  # array shapes inconsistent with each other or with the schema
    "non_finite",  # NaN/inf where a finite value is required
    "duplicate",  # the same seq twice in one batch
    "out_of_order",  # seqs not increasing / times going backwards
    "unknown_robot",  # observations before hello
    "robot_mismatch",  # message robot id differs from the sender's address
    "forbidden",  # put under a robot's key without that robot's credential (transport; never replied)
    "schema",  # batch schema differs from the one agreed at hello
    "unknown_feature",  # hello names a feature dimension the server does not know
    "unexpected",  # a server-to-robot message sent to the server
    "conflict",  # hello for a registered robot with another kind
    "limit",  # the server holds as many robots as it accepts
    "unavailable",  # the store cannot write (disk full, db vanished or read-only): not acked, retry
    "internal",  # the server failed; the robot should retry
)

#: codes whose refused content may succeed later unchanged (after a new hello, or once the server
#: is back)
RETRY_CODES = ("unknown_robot", "schema", "unavailable", "internal")

_ALLOWED_DTYPES = {"<f8": np.float64, "<f4": np.float32, "|b1": np.bool_, "<i8": np.int64, "<i4": np.int32}


class MessageError(CoopsimError):
    """A message could not be decoded or was refused; ``code`` names the reason (see ERROR_CODES)."""

    def __init__(self, code: str, detail: str, seqs: Sequence[int] = ()) -> None:
        super().__init__(f"{code}: {detail}")
        self.code = code
        self.detail = detail
        self.seqs = tuple(int(s) for s in seqs)


def schema_id(feature_names: Sequence[str]) -> str:
    """Short stable id of an ordered list of feature names (agreed at hello, repeated in batches)."""
    return hashlib.sha1("\n".join(feature_names).encode()).hexdigest()[:16]


# --------------------------------------------------------------------------------------------- messages


@dataclass(frozen=True)
class VictimSighting:
    """A robot's report of a victim: when, where (world x, y in m), who saw it, how sure (0..1)."""

    time: float
    position: tuple[float, float]
    robot_id: str
    confidence: float = 1.0


@dataclass(frozen=True)
class Hello:
    """First message of a robot: who it is and the ordered feature dims its batches carry."""

    TYPE: ClassVar[str] = "hello"
    robot_id: str
    kind: str
    feature_names: tuple[str, ...]
    version: int = PROTOCOL_VERSION


@dataclass(frozen=True)
class Welcome:
    """Server's answer to Hello: the schema id to put in batches, current map version and the highest
    seq already stored for this robot (-1 if none)."""

    TYPE: ClassVar[str] = "welcome"
    robot_id: str
    schema_id: str
    map_version: int
    last_seq: int
    version: int = PROTOCOL_VERSION


@dataclass(frozen=True, eq=False)
class ObservationBatch:
    """n observations of one robot: seqs (strictly increasing), sim times (non-decreasing), features
    (n, D) in the robot's Hello order, present (n, D) mask (False = dimension missing, value ignored),
    headings (n,) in rad (NaN = unknown), victim sightings made during these observations, and
    positions (n, 2): the robot's own world (x, y) estimate (EKF/GPS) at each observation, NaN rows =
    unknown (None = all unknown). Positions are metadata, never a state feature: the server uses them
    only to tell which observations of two robots are of the same place at the same instant."""

    TYPE: ClassVar[str] = "obs"
    robot_id: str
    kind: str
    schema_id: str
    seqs: np.ndarray
    times: np.ndarray
    features: np.ndarray
    present: np.ndarray
    headings: np.ndarray
    victim_sightings: tuple[VictimSighting, ...] = ()
    positions: np.ndarray | None = None
    version: int = PROTOCOL_VERSION

    def __len__(self) -> int:
        return int(self.seqs.shape[0])

    @property
    def xy(self) -> np.ndarray:
        """positions as an (n, 2) float64 array (NaN rows where unknown)."""
        if self.positions is None:
            return np.full((len(self), 2), np.nan)
        return np.asarray(self.positions, dtype=np.float64).reshape(len(self), 2)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ObservationBatch):
            return NotImplemented
        return (
            (self.robot_id, self.kind, self.schema_id, self.victim_sightings, self.version)
            == (other.robot_id, other.kind, other.schema_id, other.victim_sightings, other.version)
            and np.array_equal(self.seqs, other.seqs)
            and np.array_equal(self.times, other.times)
            and np.array_equal(
                np.where(self.present, self.features, np.nan),
                np.where(other.present, other.features, np.nan),
                equal_nan=True,
            )
            and np.array_equal(self.present, other.present)
            and np.array_equal(self.headings, other.headings, equal_nan=True)
            and np.array_equal(self.xy, other.xy, equal_nan=True)
        )

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True)
class Ack:
    """The server has durably stored these seqs of this robot (new or already known)."""

    TYPE: ClassVar[str] = "ack"
    robot_id: str
    seqs: tuple[int, ...]
    version: int = PROTOCOL_VERSION


@dataclass(frozen=True)
class MapRequest:
    """Ask for the current map (answered with a MapUpdate, or an empty one with version -1)."""

    TYPE: ClassVar[str] = "map_request"
    robot_id: str
    known_version: int = -1
    version: int = PROTOCOL_VERSION


@dataclass(frozen=True, eq=False)
class MapUpdate:
    """A versioned map: ``map`` is ``TopologicalMap.to_dict()`` (per-robot and per-kind links inside),
    ``annotations`` maps a state id (as str) to mission annotations (victims, visits per kind)."""

    TYPE: ClassVar[str] = "map"
    map_version: int
    time: float
    map: dict[str, Any] | None
    annotations: dict[str, Any]
    n_observations: int
    version: int = PROTOCOL_VERSION

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MapUpdate):
            return NotImplemented
        return encode(self) == encode(other)

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True)
class Error:
    """A refused message. ``seqs`` are observations permanently rejected (the robot drops them);
    ``retry`` tells whether resending the same content could succeed (e.g. after a new hello)."""

    TYPE: ClassVar[str] = "error"
    code: str
    detail: str
    robot_id: str | None = None
    seqs: tuple[int, ...] = ()
    retry: bool = False
    version: int = PROTOCOL_VERSION


Message = Hello | Welcome | ObservationBatch | Ack | MapRequest | MapUpdate | Error
MESSAGE_TYPES: dict[str, type] = {
    cls.TYPE: cls for cls in (Hello, Welcome, ObservationBatch, Ack, MapRequest, MapUpdate, Error)
}
#: messages a robot may send to the server
TO_SERVER = (Hello, ObservationBatch, MapRequest)


def make_batch(
    robot_id: str,
    kind: str,
    feature_names: Sequence[str],
    seqs: Sequence[int] | np.ndarray,
    times: Sequence[float] | np.ndarray,
    features: np.ndarray,
    present: np.ndarray | None = None,
    headings: Sequence[float] | np.ndarray | None = None,
    victim_sightings: Sequence[VictimSighting] = (),
    positions: np.ndarray | None = None,
) -> ObservationBatch:
    """Build an ObservationBatch with the right dtypes; ``present`` defaults to ``isfinite(features)``,
    ``positions`` ((n, 2), NaN = unknown) to all unknown."""
    feats = np.asarray(features, dtype=np.float64)
    if feats.ndim == 1:
        feats = feats[None, :]
    n = feats.shape[0]
    pres = np.isfinite(feats) if present is None else np.asarray(present, dtype=bool)
    heads = np.full(n, np.nan) if headings is None else np.asarray(headings, dtype=np.float64)
    return ObservationBatch(
        robot_id=robot_id,
        kind=kind,
        schema_id=schema_id(feature_names),
        seqs=np.asarray(seqs, dtype=np.int64).reshape(-1),
        times=np.asarray(times, dtype=np.float64).reshape(-1),
        features=feats,
        present=pres,
        headings=heads.reshape(-1),
        victim_sightings=tuple(victim_sightings),
        positions=np.full((n, 2), np.nan) if positions is None else np.asarray(positions, dtype=np.float64),
    )


# --------------------------------------------------------------------------------------- array codec


def encode_array(a: np.ndarray) -> dict[str, Any]:
    a = np.asarray(a)
    if a.dtype == np.bool_:
        a = a.astype("|b1")
    elif a.dtype.kind == "f":
        a = a.astype("<f8") if a.dtype.itemsize == 8 else a.astype("<f4")
    elif a.dtype.kind in "iu":
        a = a.astype("<i8")
    else:
        raise TypeError(f"cannot encode array of dtype {a.dtype}")
    a = np.ascontiguousarray(a)
    return {"__nd__": [a.dtype.str, list(a.shape), base64.b64encode(a.tobytes()).decode("ascii")]}


def decode_array(obj: Any, where: str) -> np.ndarray:
    if not isinstance(obj, dict) or set(obj) != {"__nd__"}:
        raise MessageError("bad_type", f"{where}: expected an encoded array")
    spec = obj["__nd__"]
    if not (isinstance(spec, list) and len(spec) == 3):
        raise MessageError("bad_type", f"{where}: array spec must be [dtype, shape, data]")
    dtype, shape, data = spec
    if dtype not in _ALLOWED_DTYPES:
        raise MessageError("bad_type", f"{where}: dtype {dtype!r} not allowed")
    if not (isinstance(shape, list) and len(shape) <= 3 and all(_is_int(s) and s >= 0 for s in shape)):
        raise MessageError("shape", f"{where}: bad shape {shape!r}")
    if not isinstance(data, str):
        raise MessageError("bad_type", f"{where}: array data must be a base64 string")
    count = math.prod(shape)
    if count > MAX_ARRAY_ELEMENTS:
        raise MessageError("too_large", f"{where}: {count} elements > {MAX_ARRAY_ELEMENTS}")
    itemsize = np.dtype(_ALLOWED_DTYPES[dtype]).itemsize
    if len(data) > 4 * ((count * itemsize + 2) // 3) + 4:
        raise MessageError("shape", f"{where}: data longer than shape {shape} needs")
    try:
        raw = base64.b64decode(data, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise MessageError("bad_base64", f"{where}: {exc}") from None
    if len(raw) != count * itemsize:
        raise MessageError("shape", f"{where}: {len(raw)} bytes do not fit shape {shape} of {dtype}")
    arr = np.frombuffer(raw, dtype=np.dtype(dtype)).reshape(shape)
    if dtype == "|b1" and raw and max(raw) > 1:
        raise MessageError("bad_value", f"{where}: boolean array holds values other than 0/1")
    return arr.astype(_ALLOWED_DTYPES[dtype]).copy()


#: types :func:`to_jsonable` returns as they are (a float only when finite)
_JSON_PLAIN = frozenset((str, int, bool, type(None)))


def to_jsonable(obj: Any) -> Any:
    """Nested dicts/lists/tuples/arrays/scalars -> JSON-compatible structure (arrays base64-encoded)."""
    t = type(obj)
    if t in _JSON_PLAIN or (t is float and math.isfinite(obj)):  # the leaves of a map: no recursion
        return obj
    if t is list or t is tuple:
        return [
            v if type(v) in _JSON_PLAIN or (type(v) is float and math.isfinite(v)) else to_jsonable(v)
            for v in obj
        ]
    if isinstance(obj, np.ndarray):
        return encode_array(obj)
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            if not isinstance(k, str):
                k = str(k)
            out[k] = to_jsonable(v)
        return out
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, float) and not math.isfinite(obj):
        return {"__float__": repr(obj)}
    return obj


def from_jsonable(obj: Any, where: str = "map") -> Any:
    if isinstance(obj, dict):
        if "__nd__" in obj:
            return decode_array(obj, where)
        if set(obj) == {"__float__"} and obj["__float__"] in ("nan", "inf", "-inf"):
            return float(obj["__float__"])
        return {k: from_jsonable(v, f"{where}.{k}") for k, v in obj.items()}
    if isinstance(obj, list):  # a leaf is returned as it is: no recursion, no path string for it
        return [
            from_jsonable(v, f"{where}[{i}]") if isinstance(v, dict | list) else v for i, v in enumerate(obj)
        ]
    return obj


# ---------------------------------------------------------------------------------------------- encode


def _wire(msg: Message) -> dict[str, Any]:
    if isinstance(msg, Hello):
        body = {"robot_id": msg.robot_id, "kind": msg.kind, "feature_names": list(msg.feature_names)}
    elif isinstance(msg, Welcome):
        body = {
            "robot_id": msg.robot_id,
            "schema_id": msg.schema_id,
            "map_version": msg.map_version,
            "last_seq": msg.last_seq,
        }
    elif isinstance(msg, ObservationBatch):
        body = {
            "robot_id": msg.robot_id,
            "kind": msg.kind,
            "schema_id": msg.schema_id,
            "seqs": encode_array(np.asarray(msg.seqs, dtype=np.int64)),
            "times": encode_array(np.asarray(msg.times, dtype=np.float64)),
            "features": encode_array(np.asarray(msg.features, dtype=np.float64)),
            "present": encode_array(np.asarray(msg.present, dtype=bool)),
            "headings": encode_array(np.asarray(msg.headings, dtype=np.float64)),
            "positions": encode_array(msg.xy),
            "victim_sightings": [
                {
                    "time": s.time,
                    "position": [float(s.position[0]), float(s.position[1])],
                    "robot_id": s.robot_id,
                    "confidence": s.confidence,
                }
                for s in msg.victim_sightings
            ],
        }
    elif isinstance(msg, Ack):
        body = {"robot_id": msg.robot_id, "seqs": [int(s) for s in msg.seqs]}
    elif isinstance(msg, MapRequest):
        body = {"robot_id": msg.robot_id, "known_version": msg.known_version}
    elif isinstance(msg, MapUpdate):
        body = {
            "map_version": msg.map_version,
            "time": msg.time,
            "map": to_jsonable(msg.map),
            "annotations": to_jsonable(msg.annotations),
            "n_observations": msg.n_observations,
        }
    elif isinstance(msg, Error):
        body = {
            "code": msg.code,
            "detail": msg.detail,
            "robot_id": msg.robot_id,
            "seqs": [int(s) for s in msg.seqs],
            "retry": msg.retry,
        }
    else:
        raise TypeError(f"not a message: {type(msg).__name__}")
    return {"type": msg.TYPE, "v": msg.version, **body}


def encode(msg: Message) -> bytes:
    """Message -> bytes (compact JSON, arrays base64)."""
    return json.dumps(_wire(msg), separators=(",", ":"), allow_nan=False).encode()


# ---------------------------------------------------------------------------------------------- decode


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_num(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


class _Fields:
    """Typed access to the fields of a wire object; every getter raises MessageError on misuse."""

    def __init__(self, obj: dict[str, Any], kind: str, allowed: set[str]) -> None:
        extra = set(obj) - allowed - {"type", "v"}
        if extra:
            raise MessageError("malformed", f"{kind}: unknown field(s) {sorted(extra)}")
        self.obj, self.kind = obj, kind

    def _get(self, name: str) -> Any:
        if name not in self.obj:
            raise MessageError("malformed", f"{self.kind}: missing field {name!r}")
        return self.obj[name]

    def name(self, key: str, optional: bool = False) -> str | None:
        v = self.obj.get(key) if optional else self._get(key)
        if v is None and optional:
            return None
        if not isinstance(v, str):
            raise MessageError("bad_type", f"{self.kind}.{key}: expected a string, got {type(v).__name__}")
        if not NAME_RE.match(v):
            raise MessageError("bad_value", f"{self.kind}.{key}: {v[:40]!r} is not a valid name")
        return v

    def text(self, key: str) -> str:
        v = self._get(key)
        if not isinstance(v, str):
            raise MessageError("bad_type", f"{self.kind}.{key}: expected a string, got {type(v).__name__}")
        return v[:4096]

    def int(self, key: str, lo: int | None = None) -> int:
        v = self._get(key)
        if not _is_int(v):
            raise MessageError("bad_type", f"{self.kind}.{key}: expected an integer, got {type(v).__name__}")
        if lo is not None and v < lo:
            raise MessageError("bad_value", f"{self.kind}.{key}: {v} < {lo}")
        if v > MAX_SEQ:
            raise MessageError("bad_value", f"{self.kind}.{key}: {v} > {MAX_SEQ}")
        return v

    def num(self, key: str, obj: dict[str, Any] | None = None) -> float:
        v = (obj if obj is not None else self.obj).get(key, None)
        if key not in (obj if obj is not None else self.obj):
            raise MessageError("malformed", f"{self.kind}: missing field {key!r}")
        if not _is_num(v):
            raise MessageError("bad_type", f"{self.kind}.{key}: expected a number, got {type(v).__name__}")
        if not math.isfinite(v):
            raise MessageError("non_finite", f"{self.kind}.{key}: {v}")
        return float(v)

    def boolean(self, key: str) -> bool:
        v = self._get(key)
        if not isinstance(v, bool):
            raise MessageError("bad_type", f"{self.kind}.{key}: expected true/false")
        return v

    def int_list(self, key: str, limit: int, lo: int = 0, hi: int = MAX_SEQ) -> tuple[int, ...]:
        v = self._get(key)
        if not isinstance(v, list) or not all(_is_int(x) for x in v):
            raise MessageError("bad_type", f"{self.kind}.{key}: expected a list of integers")
        if len(v) > limit:
            raise MessageError("too_large", f"{self.kind}.{key}: {len(v)} entries > {limit}")
        if any(not lo <= x <= hi for x in v):
            raise MessageError("bad_value", f"{self.kind}.{key}: an entry outside {lo}..{hi}")
        return tuple(v)

    def array(self, key: str) -> np.ndarray:
        return decode_array(self._get(key), f"{self.kind}.{key}")


def decode(data: bytes | bytearray | memoryview) -> Message:
    """Bytes -> validated message. Raises MessageError (never anything else) on bad input."""
    try:
        return _decode(data)
    except MessageError:
        raise
    except RecursionError:
        raise MessageError("malformed", "nesting too deep") from None
    except Exception as exc:  # noqa: BLE001 - a decoder must not crash its caller on any input
        raise MessageError("malformed", f"{type(exc).__name__}: {exc}") from None


def _decode(data: bytes | bytearray | memoryview) -> Message:
    if not isinstance(data, bytes | bytearray | memoryview):
        raise MessageError("bad_type", f"expected bytes, got {type(data).__name__}")
    if len(data) > MAX_MESSAGE_BYTES:
        raise MessageError("too_large", f"message of {len(data)} bytes > {MAX_MESSAGE_BYTES}")
    if len(data) == 0:
        raise MessageError("malformed", "empty message")
    try:
        obj = json.loads(bytes(data).decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise MessageError("malformed", f"not UTF-8: {exc.reason} at byte {exc.start}") from None
    except json.JSONDecodeError as exc:
        raise MessageError("malformed", f"not JSON (truncated?): {exc.msg} at char {exc.pos}") from None
    if not isinstance(obj, dict):
        raise MessageError("malformed", f"expected a JSON object, got {type(obj).__name__}")
    if "v" not in obj or "type" not in obj:
        raise MessageError("malformed", "missing 'type' or 'v' field")
    if not _is_int(obj["v"]):
        raise MessageError("version", f"protocol version must be an integer, got {obj['v']!r}"[:200])
    if obj["v"] != PROTOCOL_VERSION:
        raise MessageError(
            "version", f"protocol version {obj['v']} not supported (this is {PROTOCOL_VERSION})"
        )
    mtype = obj["type"]
    if not isinstance(mtype, str) or mtype not in MESSAGE_TYPES:
        raise MessageError("unknown_type", f"unknown message type {str(mtype)[:40]!r}")
    return _DECODERS[mtype](obj)


def _dec_hello(obj: dict[str, Any]) -> Hello:
    f = _Fields(obj, "hello", {"robot_id", "kind", "feature_names"})
    names = f._get("feature_names")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise MessageError("bad_type", "hello.feature_names: expected a list of strings")
    if not names:
        raise MessageError("bad_value", "hello.feature_names: empty")
    if len(names) > MAX_FEATURES:
        raise MessageError("too_large", f"hello.feature_names: {len(names)} > {MAX_FEATURES}")
    if len(set(names)) != len(names):
        raise MessageError("duplicate", "hello.feature_names: repeated names")
    bad = [n for n in names if not n or len(n) > MAX_STRING]
    if bad:
        raise MessageError("bad_value", f"hello.feature_names: bad name {bad[0][:40]!r}")
    return Hello(robot_id=f.name("robot_id"), kind=f.name("kind"), feature_names=tuple(names))


def _dec_welcome(obj: dict[str, Any]) -> Welcome:
    f = _Fields(obj, "welcome", {"robot_id", "schema_id", "map_version", "last_seq"})
    return Welcome(
        robot_id=f.name("robot_id"),
        schema_id=f.text("schema_id"),
        map_version=f.int("map_version", lo=-1),
        last_seq=f.int("last_seq", lo=-1),
    )


def _dec_sighting(s: Any, i: int) -> VictimSighting:
    where = f"obs.victim_sightings[{i}]"
    if not isinstance(s, dict) or set(s) != {"time", "position", "robot_id", "confidence"}:
        raise MessageError("malformed", f"{where}: expected {{time, position, robot_id, confidence}}")
    f = _Fields(s, where, {"time", "position", "robot_id", "confidence"})
    pos = s["position"]
    if not (isinstance(pos, list) and len(pos) == 2 and all(_is_num(p) for p in pos)):
        raise MessageError("bad_type", f"{where}.position: expected [x, y]")
    if not all(math.isfinite(p) for p in pos):
        raise MessageError("non_finite", f"{where}.position: {pos}")
    if not all(abs(p) <= MAX_COORD_ABS for p in pos):
        raise MessageError("bad_value", f"{where}.position: |x| or |y| > {MAX_COORD_ABS:g} m")
    conf = f.num("confidence")
    if abs(f.num("time")) > MAX_TIME_ABS:
        raise MessageError("bad_value", f"{where}.time: |time| > {MAX_TIME_ABS:g} s")
    if not 0.0 <= conf <= 1.0:
        raise MessageError("bad_value", f"{where}.confidence: {conf} not in [0, 1]")
    return VictimSighting(
        time=f.num("time"),
        position=(float(pos[0]), float(pos[1])),
        robot_id=f.name("robot_id"),
        confidence=conf,
    )


def _dec_obs(obj: dict[str, Any]) -> ObservationBatch:
    keys = {
        "robot_id",
        "kind",
        "schema_id",
        "seqs",
        "times",
        "features",
        "present",
        "headings",
        "positions",
        "victim_sightings",
    }
    f = _Fields(obj, "obs", keys)
    robot_id, kind, sid = f.name("robot_id"), f.name("kind"), f.text("schema_id")
    seqs, times = f.array("seqs"), f.array("times")
    feats, pres, heads = f.array("features"), f.array("present"), f.array("headings")
    pos = f.array("positions")
    if seqs.dtype.kind != "i":
        raise MessageError("bad_type", f"obs.seqs: integer array expected, got {seqs.dtype}")
    for name, a in (("times", times), ("features", feats), ("headings", heads), ("positions", pos)):
        if a.dtype.kind != "f":
            raise MessageError("bad_type", f"obs.{name}: float array expected, got {a.dtype}")
    if pres.dtype != np.bool_:
        raise MessageError("bad_type", f"obs.present: boolean array expected, got {pres.dtype}")
    if seqs.ndim != 1:
        raise MessageError("shape", f"obs.seqs: 1-D expected, got shape {seqs.shape}")
    n = seqs.shape[0]
    if n == 0:
        raise MessageError("bad_value", "obs: empty batch")
    if n > MAX_BATCH_ROWS:
        raise MessageError("too_large", f"obs: {n} rows > {MAX_BATCH_ROWS}")
    if times.shape != (n,) or heads.shape != (n,):
        raise MessageError(
            "shape", f"obs: times {times.shape} / headings {heads.shape} do not match {n} seqs"
        )
    if feats.ndim != 2 or feats.shape[0] != n:
        raise MessageError("shape", f"obs.features: shape {feats.shape}, expected ({n}, D)")
    if feats.shape[1] == 0 or feats.shape[1] > MAX_FEATURES:
        raise MessageError("shape", f"obs.features: D = {feats.shape[1]} not in 1..{MAX_FEATURES}")
    if pres.shape != feats.shape:
        raise MessageError("shape", f"obs.present: shape {pres.shape} != features {feats.shape}")
    if pos.shape != (n, 2):
        raise MessageError("shape", f"obs.positions: shape {pos.shape}, expected ({n}, 2) (NaN = unknown)")
    seqs = seqs.astype(np.int64)
    if (seqs < 0).any():
        raise MessageError("bad_value", "obs.seqs: negative seq", seqs=seqs[seqs < 0].tolist())
    if (seqs > MAX_SEQ).any():
        raise MessageError("bad_value", f"obs.seqs: seq > {MAX_SEQ}", seqs=seqs[seqs > MAX_SEQ].tolist())
    d = np.diff(seqs)
    if (d == 0).any():
        dup = sorted(set(seqs[1:][d == 0].tolist()))
        raise MessageError("duplicate", f"obs.seqs: seq {dup[0]} repeated in the batch")
    if (d < 0).any():
        raise MessageError("out_of_order", "obs.seqs: not strictly increasing")
    if not np.isfinite(times).all():
        raise MessageError("non_finite", "obs.times: NaN or inf", seqs=seqs[~np.isfinite(times)].tolist())
    if (np.abs(times) > MAX_TIME_ABS).any():
        bad = np.abs(times) > MAX_TIME_ABS
        raise MessageError("bad_value", f"obs.times: |time| > {MAX_TIME_ABS:g} s", seqs=seqs[bad].tolist())
    if (np.diff(times) < 0).any():
        raise MessageError("out_of_order", "obs.times: time goes backwards as seq increases")
    feats = feats.astype(np.float64)
    bad_rows = np.nonzero((pres & ~np.isfinite(feats)).any(axis=1))[0]
    if bad_rows.size:
        r = int(bad_rows[0])
        raise MessageError(
            "non_finite",
            f"obs.features: NaN/inf in a present dimension (seq {int(seqs[r])})",
            seqs=seqs[bad_rows].tolist(),
        )
    with np.errstate(invalid="ignore"):
        bad_rows = np.nonzero((pres & (np.abs(feats) > MAX_FEATURE_ABS)).any(axis=1))[0]
    if bad_rows.size:
        raise MessageError(
            "bad_value",
            f"obs.features: |value| > {MAX_FEATURE_ABS:g} in a present dimension (seq "
            f"{int(seqs[bad_rows[0]])}; features are standardised)",
            seqs=seqs[bad_rows].tolist(),
        )
    if np.isinf(heads).any():
        raise MessageError(
            "non_finite", "obs.headings: inf (use NaN for unknown)", seqs=seqs[np.isinf(heads)].tolist()
        )
    with np.errstate(invalid="ignore"):
        bad = np.abs(heads) > MAX_HEADING_ABS
    if bad.any():
        raise MessageError(
            "bad_value", f"obs.headings: |heading| > {MAX_HEADING_ABS:g} rad", seqs=seqs[bad].tolist()
        )
    pos = pos.astype(np.float64)
    if np.isinf(pos).any():
        bad = np.isinf(pos).any(axis=1)
        raise MessageError("non_finite", "obs.positions: inf (use NaN for unknown)", seqs=seqs[bad].tolist())
    with np.errstate(invalid="ignore"):
        bad = (np.abs(pos) > MAX_COORD_ABS).any(axis=1)
    if bad.any():
        raise MessageError(
            "bad_value", f"obs.positions: |x| or |y| > {MAX_COORD_ABS:g} m", seqs=seqs[bad].tolist()
        )
    half = np.isnan(pos).any(axis=1) & ~np.isnan(pos).all(axis=1)
    if half.any():
        raise MessageError(
            "bad_value",
            f"obs.positions: x or y alone is NaN (seq {int(seqs[half][0])}); give both or neither",
            seqs=seqs[half].tolist(),
        )
    sightings = f._get("victim_sightings")
    if not isinstance(sightings, list):
        raise MessageError("bad_type", "obs.victim_sightings: expected a list")
    if len(sightings) > MAX_SIGHTINGS:
        raise MessageError("too_large", f"obs.victim_sightings: {len(sightings)} > {MAX_SIGHTINGS}")
    return ObservationBatch(
        robot_id=robot_id,
        kind=kind,
        schema_id=sid,
        seqs=seqs,
        times=times.astype(np.float64),
        features=np.where(pres, feats, np.nan),
        present=pres,
        headings=heads.astype(np.float64),
        victim_sightings=tuple(_dec_sighting(s, i) for i, s in enumerate(sightings)),
        positions=pos,
    )


def _dec_ack(obj: dict[str, Any]) -> Ack:
    f = _Fields(obj, "ack", {"robot_id", "seqs"})
    return Ack(robot_id=f.name("robot_id"), seqs=f.int_list("seqs", MAX_BATCH_ROWS * 10))


def _dec_map_request(obj: dict[str, Any]) -> MapRequest:
    f = _Fields(obj, "map_request", {"robot_id", "known_version"})
    return MapRequest(robot_id=f.name("robot_id"), known_version=f.int("known_version", lo=-1))


def _dec_map(obj: dict[str, Any]) -> MapUpdate:
    f = _Fields(obj, "map", {"map_version", "time", "map", "annotations", "n_observations"})
    m = f._get("map")
    if m is not None and not isinstance(m, dict):
        raise MessageError("bad_type", "map.map: expected an object or null")
    ann = f._get("annotations")
    if not isinstance(ann, dict):
        raise MessageError("bad_type", "map.annotations: expected an object")
    return MapUpdate(
        map_version=f.int("map_version", lo=-1),
        time=f.num("time"),
        map=None if m is None else from_jsonable(m, "map.map"),
        annotations=from_jsonable(ann, "map.annotations"),
        n_observations=f.int("n_observations", lo=0),
    )


def _dec_error(obj: dict[str, Any]) -> Error:
    f = _Fields(obj, "error", {"code", "detail", "robot_id", "seqs", "retry"})
    return Error(
        code=f.text("code"),
        detail=f.text("detail"),
        robot_id=f.name("robot_id", optional=True),
        # an error may echo the refused seqs themselves (negative, or beyond MAX_SEQ): any int64
        seqs=f.int_list("seqs", MAX_BATCH_ROWS * 10, lo=-(2**63), hi=2**63 - 1),
        retry=f.boolean("retry"),
    )


_DECODERS = {
    "hello": _dec_hello,
    "welcome": _dec_welcome,
    "obs": _dec_obs,
    "ack": _dec_ack,
    "map_request": _dec_map_request,
    "map": _dec_map,
    "error": _dec_error,
}


def error_for(exc: MessageError, robot_id: str | None = None) -> Error:
    """The Error reply for a refused message."""
    retry = exc.code in RETRY_CODES
    return Error(code=exc.code, detail=exc.detail[:1000], robot_id=robot_id, seqs=exc.seqs, retry=retry)


def as_mapping(msg: Message) -> Mapping[str, Any]:
    """The wire object of a message (for logs and docs)."""
    return _wire(msg)


__all__ = [
    "PROTOCOL_VERSION",
    "ERROR_CODES",
    "MessageError",
    "VictimSighting",
    "Hello",
    "Welcome",
    "ObservationBatch",
    "Ack",
    "MapRequest",
    "MapUpdate",
    "Error",
    "Message",
    "MESSAGE_TYPES",
    "TO_SERVER",
    "make_batch",
    "encode",
    "decode",
    "error_for",
    "schema_id",
    "encode_array",
    "decode_array",
    "to_jsonable",
    "from_jsonable",
]
