"""Reading a run's Rerun recording back, without a viewer (DESIGN.md §8).

:func:`read_recording` turns a ``.rrd`` written by :class:`coopsim.record.Recorder` into plain numpy
arrays (:class:`RunRecording`); :func:`summary` prints what happened; :func:`write_plots` saves the
figures people look at: localization posteriors per robot (thesis figures 3.9/6.15), number of states
over time (figure 5.9), the transition matrix per robot kind (table 6.4) and the headings between
states (table 6.5).
"""

from __future__ import annotations

import logging
import re
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from coopsim.errors import CoopsimError
from coopsim.eval.metrics import FOUND_RADIUS_M, VictimScore, score_victims
from coopsim.record import APPLICATION_ID, KIND_COLORS, LINK_MIN, PLAN_LAYERS, SCHEMA, Footprint, SitePlan

log = logging.getLogger(__name__)

#: the position in a ``victim_reported`` event text: "... reports a victim at (12.3, -4.5) ..."
_AT_XY = re.compile(r"at \((-?\d+(?:\.\d*)?), (-?\d+(?:\.\d*)?)\)")
#: the mission's event text prefix: "[kind] t=12.3s "
_PREFIX = re.compile(r"^\[[^\]]*\] (?:t=-?\d+(?:\.\d*)?s )?")
#: why the run ended, in the mission's end event: "end at t=300.0s (time_limit): ..."
_ENDED = re.compile(r"end at t=[-\d.]+s \((\w+)\)")
#: a victim reached: "atrvjr_0 reached victim v_west_street at (10.0, 32.0)"
_REACHED = re.compile(r"^\S+ reached victim \S+ at \(")
_FAILED = "mission failed: "


class RecordingError(CoopsimError):
    """A recording that is missing, corrupt or not a coopsim run."""


@dataclass
class Series:
    """A scalar time series: ``t`` (sim time, s), ``step`` and ``v``."""

    t: np.ndarray
    step: np.ndarray
    v: np.ndarray


@dataclass
class Posterior:
    """A robot's localization posteriors as a (time × state) matrix: ``P[k, j]`` = P(q = ``ids[j]``)
    at ``t[k]`` (0 where state ``ids[j]`` did not exist then)."""

    t: np.ndarray
    step: np.ndarray
    ids: np.ndarray
    P: np.ndarray


@dataclass
class RunRecording:
    path: Path
    robots: list[str] = field(default_factory=list)
    #: robot -> quantity ("x", "y", "z", "yaw", "x_est", "y_est", "z_est", "yaw_est") -> series
    poses: dict[str, dict[str, Series]] = field(default_factory=dict)
    #: robot -> state id -> posterior series (the columns of :attr:`posterior_matrix`)
    posteriors: dict[str, dict[int, Series]] = field(default_factory=dict)
    #: robot -> most probable state id series
    membership: dict[str, Series] = field(default_factory=dict)
    n_states: Series | None = None
    #: robot kind -> (state_ids, A, theta in degrees) of the LAST map version
    links: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)
    #: robot kind -> number of graph versions logged
    graph_versions: dict[str, int] = field(default_factory=dict)
    #: (sim time, text)
    events: list[tuple[float, str]] = field(default_factory=list)
    victims_true: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    #: the victims' names and their status at the end of the run ("unfound", "found by ...", "reached ...")
    victim_names: list[str] = field(default_factory=list)
    victim_status: list[str] = field(default_factory=list)
    #: state positions (id -> (x, y)) of the last map version, for display
    state_xy: dict[int, tuple[float, float]] = field(default_factory=dict)
    plan: SitePlan | None = None
    n_images: int = 0
    #: robot -> camera -> number of full-resolution detection keyframes
    keyframes: dict[str, dict[str, int]] = field(default_factory=dict)

    @property
    def duration(self) -> float:
        ends = [s.t[-1] for d in self.poses.values() for s in d.values() if len(s.t)]
        return float(max(ends)) if ends else 0.0

    def events_of(self, kind: str) -> list[tuple[float, str]]:
        tag = f"[{kind}]"
        return [(t, txt) for t, txt in self.events if txt.startswith(tag)]

    def victim_reports(self) -> list[tuple[float, float, float]]:
        """``(t, x, y)`` of every ``victim_reported`` event whose text gives a position ``at (x, y)``."""
        out = []
        for t, txt in self.events_of("victim_reported"):
            m = _AT_XY.search(txt)
            if m:
                out.append((t, float(m.group(1)), float(m.group(2))))
        return out

    def _texts(self, *kinds: str) -> list[tuple[float, str]]:
        out = [(t, _PREFIX.sub("", txt)) for k in kinds for t, txt in self.events_of(k)]
        return sorted(out, key=lambda e: e[0])

    def failures(self) -> list[tuple[float, str]]:
        """``(t, reason)`` of the mission's failure events ("mission failed: atrvjr_0 flipped at 50.1 s",
        logged as ``failure`` or ``mission`` events)."""
        texts = self._texts("failure", "mission")
        return [(t, x.removeprefix(_FAILED)) for t, x in texts if x.startswith(_FAILED)]

    def terminations(self) -> list[tuple[float, str]]:
        """``(t, robot)`` of every robot the env terminated (flipped or crashed)."""
        return [(t, x.split()[0]) for t, x in self._texts("mission") if x.endswith(" terminated")]

    def outages(self) -> dict[str, list[tuple[float, float | None]]]:
        """robot -> ``(start, end)`` of each stretch out of radio contact with the base (``end`` None: still
        out at the end of the run), from the ``link_lost`` / ``link_restored`` events."""
        out: dict[str, list[tuple[float, float | None]]] = {}
        for t, x in sorted(self._texts("link_lost") + self._texts("link_restored")):
            robot = x.split()[0]
            spans = out.setdefault(robot, [])
            if " out of radio contact" in x:
                spans.append((t, None))
            elif spans and spans[-1][1] is None:
                spans[-1] = (spans[-1][0], t)
        return out

    def victims_reached(self) -> list[tuple[float, str]]:
        """``(t, text)`` of the victims the ground robots reached ("atrvjr_0 reached victim v_x at (x, y)",
        logged as ``victim_reached`` or ``mission`` events)."""
        return [(t, x) for t, x in self._texts("victim_reached", "mission") if _REACHED.match(x)]

    @property
    def ended(self) -> str | None:
        """Why the run ended (``all_reached``, ``time_limit``, ``flip``, ``crash``), from the mission's end
        event; None when the recording has none (an interrupted run, or an older recording)."""
        for _t, txt in reversed(self.events_of("mission")):
            m = _ENDED.search(txt)
            if m:
                return m.group(1)
        return None

    def victim_score(self, radius: float = FOUND_RADIUS_M) -> VictimScore:
        """The reports scored against the true victims with the 5 m rule (:func:`score_victims`)."""
        return score_victims(self.victim_reports(), self.victims_true[:, :2], radius)

    def posterior_matrix(self, robot: str) -> Posterior | None:
        """The robot's posteriors as one (time × state id) matrix, states in id order."""
        post = self.posteriors.get(robot)
        if not post:
            return None
        steps = np.unique(np.concatenate([s.step for s in post.values()]))
        ids = np.array(sorted(post), dtype=np.int64)
        P = np.zeros((len(steps), len(ids)))
        t = np.zeros(len(steps))
        for j, sid in enumerate(ids):
            sr = post[int(sid)]
            k = np.searchsorted(steps, sr.step)
            P[k, j] = sr.v
            t[k] = sr.t
        return Posterior(t, steps, ids, P)


def _times(rb) -> tuple[np.ndarray, np.ndarray]:
    names = rb.schema.names
    t = (
        rb.column("sim_time").cast("int64").to_numpy(zero_copy_only=False) / 1e9
        if "sim_time" in names
        else np.zeros(rb.num_rows)
    )
    s = (
        rb.column("step").to_numpy(zero_copy_only=False)
        if "step" in names
        else np.zeros(rb.num_rows, dtype=int)
    )
    return np.asarray(t, dtype=float), np.asarray(s, dtype=np.int64)


def _merge(series: Series | None, t: np.ndarray, s: np.ndarray, v: np.ndarray) -> Series:
    if series is None:
        return Series(t, s, v)
    return Series(
        np.concatenate([series.t, t]), np.concatenate([series.step, s]), np.concatenate([series.v, v])
    )


def _sorted(series: Series) -> Series:
    order = np.argsort(series.step, kind="stable")
    return Series(series.t[order], series.step[order], series.v[order])


def _column(rb, name: str) -> list:
    if name not in rb.schema.names:
        raise KeyError(name)
    return rb.column(name).to_pylist()


def _scalars(rb) -> np.ndarray:
    return np.array([row[0] if row else np.nan for row in _column(rb, "Scalars:scalars")], dtype=float)


def _tensor(cell) -> np.ndarray:
    return np.asarray(cell["buffer"], dtype=float).reshape([int(d) for d in cell["shape"]])


def _yaw(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q.T
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _unpack_rgb(c: int) -> tuple[float, float, float]:
    c = int(c)
    return ((c >> 24) & 255) / 255, ((c >> 16) & 255) / 255, ((c >> 8) & 255) / 255


def _check_schema(path: Path, reader, store) -> None:
    """The recording's ``/coopsim`` entry must name :data:`SCHEMA` (a foreign layout is refused by name)."""
    found = None
    try:
        for ch in reader.stream(store=store).filter(content="/coopsim").to_chunks():
            if ch.entity_path == "/coopsim":
                rows = _column(ch.to_record_batch(), "TextDocument:text")
                found = rows[0][0] if rows and rows[0] else None
    except KeyError:
        found = "?"
    except Exception as exc:  # noqa: BLE001 - the reader raises several error types for bad files
        raise RecordingError(f"{path}: corrupt recording ({exc})") from None
    if found is None:
        raise RecordingError(
            f"{path}: not a coopsim recording of schema {SCHEMA!r} (no /coopsim schema entry: an older "
            "coopsim version or another program wrote it)"
        )
    if found != SCHEMA:
        raise RecordingError(f"{path}: recording schema {found!r}, this coopsim reads {SCHEMA!r}")


def read_recording(path: str | Path) -> RunRecording:
    """Read a coopsim recording; raises :class:`RecordingError` on a missing, corrupt or foreign file
    (another application, another schema, or an entity whose components are not the ones expected)."""
    import rerun.chunk as rc

    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such recording")
    try:
        reader = rc.RrdReader(path)
        stores = reader.recordings()
    except Exception as exc:  # the reader raises several error types for bad files
        raise RecordingError(f"{path}: not a readable Rerun recording ({exc})") from None
    if not stores:
        raise RecordingError(f"{path}: the file holds no recording")
    store = stores[0]
    if store.application_id != APPLICATION_ID:
        raise RecordingError(
            f"{path}: recording of application {store.application_id!r}, "
            f"not a coopsim run ({APPLICATION_ID!r})"
        )
    _check_schema(path, reader, store)
    try:
        chunks = reader.stream(store=store).to_chunks()
    except Exception as exc:  # noqa: BLE001
        raise RecordingError(f"{path}: corrupt recording ({exc})") from None
    out = RunRecording(path=path)
    state = _ReadState()
    for ch in chunks:
        try:
            _read_chunk(out, state, ch)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise RecordingError(
                f"{path}: entity {ch.entity_path}: not the coopsim layout of schema {SCHEMA!r} "
                f"({type(exc).__name__}: {exc})"
            ) from None
    for kind, d in state.link_parts.items():
        if {"A", "theta", "state_ids"} <= d.keys():
            out.links[kind] = (d["state_ids"].astype(np.int64), d["A"], d["theta"])
    for robot, d in out.poses.items():
        out.poses[robot] = {q: _sorted(sr) for q, sr in d.items()}
    for robot, d in state.post.items():
        out.posteriors[robot] = {}
        for sid, rows in sorted(d.items()):
            a = np.array(rows, dtype=float).reshape(-1, 3)
            out.posteriors[robot][sid] = _sorted(Series(a[:, 0], a[:, 1].astype(np.int64), a[:, 2]))
    out.membership = {r: _sorted(sr) for r, sr in out.membership.items()}
    if out.n_states is not None:
        out.n_states = _sorted(out.n_states)
    if state.victims is not None:
        pts, labels = state.victims[1:]
        out.victims_true = np.asarray(pts, dtype=float).reshape(-1, 3)
        split = [lab.split(": ", 1) for lab in labels]
        out.victim_names = [p[0] for p in split]
        out.victim_status = [p[1] if len(p) > 1 else "" for p in split]
    if state.plan:
        size = (100.0, 100.0)
        site = [f for f in state.plan if f.layer == "site"]
        if site:
            size = tuple(float(v) for v in site[0].polygon.max(axis=0))
        out.plan = SitePlan(size, state.plan)  # type: ignore[arg-type]
    out.events.sort(key=lambda e: e[0])
    out.robots = sorted(set(out.poses) | set(out.posteriors))
    return out


@dataclass
class _ReadState:
    last_link_step: dict[tuple[str, str], int] = field(default_factory=dict)
    link_parts: dict[str, dict[str, np.ndarray]] = field(default_factory=lambda: defaultdict(dict))
    victims: tuple[int, list, list] | None = None
    states_step: int = -1
    post: dict[str, dict[int, list[tuple[float, int, float]]]] = field(default_factory=dict)
    plan: list[Footprint] = field(default_factory=list)


def _read_chunk(out: RunRecording, st: _ReadState, ch) -> None:
    ep = ch.entity_path
    parts = ep.strip("/").split("/")
    rb = ch.to_record_batch()
    names = rb.schema.names
    if ep == "/events":
        t, _ = _times(rb)
        out.events.extend((float(ti), row[0]) for ti, row in zip(t, _column(rb, "TextLog:text"), strict=True))
        return
    if parts[:2] == ["world", "plan"] and len(parts) == 3:
        labels = _column(rb, "LineStrips3D:labels")[0]
        colors = _column(rb, "LineStrips3D:colors")[0]
        for k, (strip, name) in enumerate(zip(_column(rb, "LineStrips3D:strips")[0], labels, strict=True)):
            poly = np.asarray(strip, dtype=float)[:-1, :2]
            st.plan.append(Footprint(parts[2], name, poly, _unpack_rgb(colors[min(k, len(colors) - 1)])))
        return
    if "EncodedImage:blob" in names:
        if parts[:1] == ["robots"] and len(parts) == 4 and parts[2] == "keyframes":
            d = out.keyframes.setdefault(parts[1], {})
            d[parts[3]] = d.get(parts[3], 0) + rb.num_rows
        else:
            out.n_images += rb.num_rows
        return
    if ch.is_static:
        return
    t, s = _times(rb)
    if ep == "/world/victims":
        i = int(np.argmax(s))
        if st.victims is None or s[i] >= st.victims[0]:
            st.victims = (int(s[i]), _column(rb, "Points3D:positions")[i], _column(rb, "Points3D:labels")[i])
    elif parts[:2] in (["world", "robots"], ["world", "estimates"]) and len(parts) == 3:
        tr = np.asarray(_column(rb, "Transform3D:translation"), dtype=float).reshape(-1, 3)
        q = np.asarray(_column(rb, "Transform3D:quaternion"), dtype=float).reshape(-1, 4)
        suffix = "" if parts[1] == "robots" else "_est"
        d = out.poses.setdefault(parts[2], {})
        for name, v in (("x", tr[:, 0]), ("y", tr[:, 1]), ("z", tr[:, 2]), ("yaw", _yaw(q))):
            d[name + suffix] = _merge(d.get(name + suffix), t, s, v)
    elif parts[:1] == ["posterior"] and len(parts) == 2:
        d = st.post.setdefault(parts[1], {})
        for ti, si, vals, ids in zip(
            t, s, _column(rb, "BarChart:values"), _column(rb, "BarChart:abscissa"), strict=True
        ):
            v, sid = _tensor(vals[0]).ravel(), _tensor(ids[0]).ravel().astype(np.int64)
            if v.shape != sid.shape:
                raise ValueError(f"{len(v)} posterior values for {len(sid)} state ids")
            for j, p in zip(sid.tolist(), v.tolist(), strict=True):
                d.setdefault(j, []).append((ti, si, p))
    elif parts[:1] == ["robots"] and len(parts) == 3 and parts[2] == "state":
        out.membership[parts[1]] = _merge(out.membership.get(parts[1]), t, s, _scalars(rb))
    elif ep == "/map/n_states":
        out.n_states = _merge(out.n_states, t, s, _scalars(rb))
    elif ep == "/world/map/states" and "Points3D:labels" in names:
        i = int(np.argmax(s))
        if s[i] >= st.states_step:
            st.states_step = int(s[i])
            labels = _column(rb, "Points3D:labels")[i]
            pts = _column(rb, "Points3D:positions")[i]
            out.state_xy = {
                int(lab[1:]): (float(p[0]), float(p[1])) for lab, p in zip(labels, pts, strict=True)
            }
    elif parts[:1] == ["map"] and len(parts) == 3 and parts[2] in ("A", "theta", "state_ids"):
        kind, what = parts[1], parts[2]
        cells = _column(rb, "Tensor:data")
        i = int(np.argmax(s)) if len(s) else 0
        if len(cells) and s[i] >= st.last_link_step.get((kind, what), -1):
            st.last_link_step[(kind, what)] = int(s[i])
            st.link_parts[kind][what] = _tensor(cells[i][0])
    elif parts[:1] == ["map"] and len(parts) == 3 and parts[2] == "graph":
        out.graph_versions[parts[1]] = out.graph_versions.get(parts[1], 0) + rb.num_rows


def summary(run: RunRecording) -> str:
    """A human-readable summary of a recording."""
    lines = [
        f"recording: {run.path}",
        f"duration: {run.duration:.1f} s sim time",
        f"robots: {', '.join(run.robots)}",
    ]
    for r in run.robots:
        d = run.poses.get(r, {})
        if "x" in d and len(d["x"].v) > 1:
            path = float(np.sum(np.hypot(np.diff(d["x"].v), np.diff(d["y"].v))))
            lines.append(f"  {r}: {len(d['x'].v)} poses, path length {path:.1f} m")
        if r in run.membership and len(run.membership[r].v):
            visited = np.unique(run.membership[r].v[np.isfinite(run.membership[r].v)]).astype(int)
            lines.append(f"  {r}: visited states {', '.join(f's{v}' for v in visited)}")
    if run.n_states is not None and len(run.n_states.v):
        ns = run.n_states.v
        lines.append(
            f"map: {int(ns[-1])} states at the end (min {int(ns.min())}, max {int(ns.max())}, "
            f"{len(ns)} versions)"
        )
        changes = [0] + [i for i in range(1, len(ns)) if ns[i] != ns[i - 1]]
        shown = changes if len(changes) <= 12 else changes[:6] + changes[-6:]
        steps = [f"{run.n_states.t[i]:.0f} s: {int(ns[i])}" for i in shown]
        if len(shown) < len(changes):
            steps.insert(6, "...")
        lines.append("map states over time: " + ", ".join(steps))
    for kind, (ids, A, _theta) in sorted(run.links.items()):
        lines.append(
            f"links ({kind}): {len(ids)} states, "
            f"{int(np.sum((A >= LINK_MIN) & ~np.eye(len(ids), dtype=bool)))} links a_ij >= {LINK_MIN:g}"
        )
    lines.append(f"victims in the scenario: {len(run.victims_true)}")
    score = run.victim_score()
    text = f"victims found: {score.n_found} of {score.n_victims} (reported within {FOUND_RADIUS_M:g} m)"
    if score.n_found:
        text += f", first at {score.time_to_first:.1f} s"
        if score.n_found == score.n_victims:
            text += f", all at {score.time_to_all:.1f} s"
    lines.append(text)
    lines.append(
        f"victim reports: {score.n_reports} ({score.n_duplicates} duplicates, {score.n_false} false)"
    )
    reached = run.victims_reached()
    if reached:
        lines.append(
            f"victims reached by the ground robots: {len(reached)}, first at {reached[0][0]:.1f} s, "
            f"last at {reached[-1][0]:.1f} s"
        )
    if run.victim_names:
        missed = [n for n, st in zip(run.victim_names, run.victim_status, strict=True) if st == "unfound"]
        lines.append("missed victims: " + (", ".join(missed) if missed else "none"))
        for name, st in zip(run.victim_names, run.victim_status, strict=True):
            lines.append(f"  {name}: {st}")
    lines.append(f"ended: {run.ended or 'unknown (no end event)'}")
    for _t, reason in run.failures():
        lines.append(f"mission FAILED: {reason}")
    for t, robot in run.terminations():
        lines.append(f"terminated: {robot} at {t:.1f} s (flipped or crashed)")
    outages = run.outages()
    for robot in sorted(outages):
        spans = outages[robot]
        total = sum((e if e is not None else run.duration) - b for b, e in spans)
        shown = ", ".join(f"{b:.0f}-{'end' if e is None else f'{e:.0f}'} s" for b, e in spans[:8])
        more = f" (+{len(spans) - 8} more)" if len(spans) > 8 else ""
        lines.append(f"comms outages {robot}: {len(spans)}, {total:.0f} s out of contact: {shown}{more}")
    if not outages:
        lines.append("comms outages: none")
    lines.append(f"camera frames: {run.n_images}")
    kf = {f"{r}/{c}": n for r, d in sorted(run.keyframes.items()) for c, n in sorted(d.items())}
    lines.append("detection keyframes: " + (", ".join(f"{k} {n}" for k, n in kf.items()) or "none"))
    counts: dict[str, int] = defaultdict(int)
    for _t, txt in run.events:
        counts[txt.split("]", 1)[0].lstrip("[")] += 1
    lines.append("events: " + (", ".join(f"{k} {v}" for k, v in sorted(counts.items())) or "none"))
    return "\n".join(lines)


#: matplotlib colour per robot kind (as the recording's :data:`coopsim.record.KIND_COLORS`)
PLOT_KIND_COLORS = {k: tuple(c / 255 for c in rgb) for k, rgb in KIND_COLORS.items()}


def draw_site_plan(ax, plan: SitePlan, places: bool = True) -> None:
    """Draw the scenery seen from above (site edge, terrain and water, GPS-denied zones, places,
    buildings and rubble, walls, debris, trees, cars, base station) on a matplotlib axis."""
    import matplotlib.patches as mp

    style = {
        "site": dict(fill=False, ec="0.3", lw=1.5),
        "terrain": dict(alpha=0.35, lw=0),
        "water": dict(alpha=0.8, lw=0),
        "gps_denied": dict(fill=False, hatch="//", ec="0.45", lw=0.6),
        "place": dict(fill=False, ec="tab:green", lw=0.6, ls=":"),
        "building": dict(alpha=0.9, ec="0.2", lw=0.5),
        "rubble": dict(alpha=0.7, ec="0.3", lw=0.5, hatch=".."),
        "wall": dict(alpha=1.0, lw=0.3, ec="0.2"),
        "debris": dict(alpha=0.85, ec="saddlebrown", lw=0.6),
        "tree": dict(alpha=0.55, lw=0),
        "car": dict(alpha=0.9, ec="0.2", lw=0.4),
        "base": dict(alpha=1.0, ec="k", lw=0.8),
    }
    first: set[str] = set()
    for layer in PLAN_LAYERS:
        if layer == "place" and not places:
            continue
        for f in plan.layer(layer):
            kw = dict(style[layer])
            if kw.get("fill", True):
                kw.setdefault("fc", f.color)
            label = None
            if layer not in first and layer != "site":
                first.add(layer)
                label = {"gps_denied": "GPS-denied", "base": "base station"}.get(layer, layer)
            ax.add_patch(
                mp.Polygon(f.polygon, closed=True, zorder=0 if layer != "base" else 3, label=label, **kw)
            )
            if layer in ("place", "gps_denied", "base"):
                c = f.polygon.mean(axis=0)
                ax.annotate(f.name, c, fontsize=6, color="0.35", ha="center", va="center", zorder=1)
    sx, sy = plan.size
    ax.set_xlim(-2, sx + 2)
    ax.set_ylim(-2, sy + 2)
    ax.set_aspect("equal")


def draw_links(ax, state_xy: dict[int, tuple[float, float]], links: dict, min_a: float = LINK_MIN) -> None:
    """The map's states (labelled ``s<id>``) at their display positions and each kind's links in its
    own colour, width by probability (the blimp's slightly offset so both stay visible).

    Each kind's links are one ``LineCollection`` (a segment a link, its width 0.4 + 3 a_ij): one artist
    where a ``Line2D`` a link made the plot's cost grow with the number of links (a 2-hour map of 37
    states has hundreds; docs/mission.md "Long missions", Report)."""
    from matplotlib.collections import LineCollection

    for k, (kind, (ids, A, _theta)) in enumerate(sorted(links.items())):
        color = PLOT_KIND_COLORS.get(kind, (0.4, 0.4, 0.4))
        off = np.array([0.4, 0.4]) * k
        segs, widths = [], []
        for a, i in enumerate(ids):
            for b, j in enumerate(ids):
                if a == b or A[a, b] < min_a or int(i) not in state_xy or int(j) not in state_xy:
                    continue
                segs.append((np.add(state_xy[int(i)], off), np.add(state_xy[int(j)], off)))
                widths.append(0.4 + 3 * A[a, b])
        if segs:
            ax.add_collection(
                LineCollection(
                    segs,
                    colors=[color],
                    linewidths=widths,
                    alpha=0.7,
                    zorder=2,
                    capstyle="projecting",  # as a Line2D's solid_capstyle
                    label=f"links {kind}",
                ),
                autolim=True,
            )
    if state_xy:
        xy = np.array(list(state_xy.values()))
        ax.plot(
            xy[:, 0], xy[:, 1], "s", color="gold", mec="k", ms=5, zorder=4, label="map states (mean position)"
        )
        for sid, (x, y) in state_xy.items():
            ax.annotate(f"s{sid}", (x, y), fontsize=6, xytext=(3, 3), textcoords="offset points", zorder=5)


def _place_track(run: RunRecording, robot: str, t: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Index of the ground-truth place the robot is in at each time ``t`` (−1: none), and the names."""
    from coopsim.scenario.checks import point_in_polygon

    places = run.plan.layer("place") if run.plan is not None else []
    d = run.poses.get(robot, {})
    if not places or "x" not in d or not len(d["x"].t):
        return np.full(len(t), -1), []
    i = np.clip(np.searchsorted(d["x"].t, t), 0, len(d["x"].t) - 1)
    xs, ys = d["x"].v[i], d["y"].v[i]
    idx = np.full(len(t), -1)
    for k, (x, y) in enumerate(zip(xs, ys, strict=True)):
        for j, f in enumerate(places):
            if point_in_polygon((x, y), [tuple(p) for p in f.polygon]):
                idx[k] = j
                break
    return idx, [f.name for f in places]


def write_plots(run: RunRecording, out_dir: str | Path) -> list[Path]:
    """Save the review figures as PNG files in ``out_dir``; returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def save(fig, name: str) -> None:
        p = out / name
        fig.savefig(p, dpi=110, bbox_inches="tight")
        plt.close(fig)
        written.append(p)

    for r in run.robots:
        pm = run.posterior_matrix(r)
        fig, (ax, axp) = plt.subplots(
            2, 1, figsize=(10, 5), sharex=True, gridspec_kw={"height_ratios": [5, 1]}, constrained_layout=True
        )
        if pm is not None and len(pm.t):
            t_edges = np.r_[pm.t, pm.t[-1] + (np.median(np.diff(pm.t)) if len(pm.t) > 1 else 1.0)]
            im = ax.pcolormesh(
                t_edges, np.arange(len(pm.ids) + 1) - 0.5, pm.P.T, cmap="magma", vmin=0, vmax=1
            )
            fig.colorbar(im, ax=ax, label="P(q_t = s | O)", shrink=0.9)
            step = max(1, len(pm.ids) // 25)
            ax.set_yticks(range(0, len(pm.ids), step), [f"s{i}" for i in pm.ids[::step]], fontsize=7)
            if r in run.membership:
                m = run.membership[r]
                row = {int(s): k for k, s in enumerate(pm.ids)}
                y = np.array([row.get(int(v), np.nan) for v in m.v], dtype=float)
                ax.plot(m.t, y, ".", color="cyan", ms=1.5, label="most probable state")
                ax.legend(fontsize=7, loc="upper left")
            idx, names = _place_track(run, r, pm.t)
            if names:
                cmap = plt.get_cmap("tab20", max(len(names), 1))
                colors = np.array([cmap(i) if i >= 0 else (1, 1, 1, 1) for i in idx])
                axp.imshow(colors[None, :, :3], aspect="auto", extent=(pm.t[0], t_edges[-1], 0, 1))
                for j, name in enumerate(names):
                    sel = np.nonzero(idx == j)[0]
                    if len(sel):
                        axp.text(pm.t[sel[len(sel) // 2]], 0.5, name, fontsize=6, ha="center", va="center")
                axp.set_yticks([])
                axp.set_ylabel("true place", fontsize=7, rotation=0, ha="right", va="center")
        else:
            ax.text(0.5, 0.5, "no localization posterior recorded", ha="center", transform=ax.transAxes)
        ax.set(ylabel="state id", title=f"localization posterior over the states (time × state) — {r}")
        axp.set(xlabel="sim time [s]")
        save(fig, f"posterior_{r}.png")

    fig, ax = plt.subplots(figsize=(7, 3))
    if run.n_states is not None:
        ax.step(run.n_states.t, run.n_states.v, where="post")
    ax.set(xlabel="sim time [s]", ylabel="number of states", title="map states over time (cf. figure 5.9)")
    save(fig, "n_states.png")

    score = run.victim_score()
    fig, ax = plt.subplots(figsize=(7, 3))
    t_end = max(run.duration, *(score.found_times or (0.0,)))
    ax.step([0.0, *score.found_times, t_end], [0, *range(1, score.n_found + 1), score.n_found], where="post")
    ax.axhline(score.n_victims, color="grey", ls="--", lw=1, label=f"{score.n_victims} victims")
    ax.set(
        xlabel="sim time [s]",
        ylabel="victims found",
        title=f"victims found (reported within {FOUND_RADIUS_M:g} m)",
        ylim=(0, max(score.n_victims, 1) + 0.5),
    )
    ax.legend(fontsize=7, loc="lower right")
    save(fig, "victims.png")

    for kind, (ids, A, theta) in sorted(run.links.items()):
        labels = [f"s{i}" for i in ids]
        for name, M, cmap, title in (
            ("transitions", A, "viridis", f"transition matrix A — {kind} (cf. table 6.4)"),
            ("headings", theta, "twilight", f"headings θ_ij [deg] — {kind} (cf. table 6.5)"),
        ):
            fig, ax = plt.subplots(figsize=(1.2 + 0.45 * max(len(ids), 4), 1 + 0.4 * max(len(ids), 4)))
            im = ax.imshow(np.ma.masked_invalid(M), cmap=cmap)
            ax.set_xticks(range(len(ids)), labels, fontsize=7, rotation=90)
            ax.set_yticks(range(len(ids)), labels, fontsize=7)
            ax.set(title=title, xlabel="to", ylabel="from")
            fig.colorbar(im, ax=ax, shrink=0.8)
            save(fig, f"{name}_{kind}.png")

    if run.robots:
        fig, ax = plt.subplots(figsize=(10, 8))
        if run.plan is not None:
            draw_site_plan(ax, run.plan)
        draw_links(ax, run.state_xy, run.links)
        for r in run.robots:
            d = run.poses.get(r, {})
            if "x" in d:
                ax.plot(d["x"].v, d["y"].v, lw=1.2, label=f"{r} truth", zorder=6)
            if "x_est" in d:
                ax.plot(d["x_est"].v, d["y_est"].v, lw=0.8, ls="--", label=f"{r} estimate", zorder=6)
        for k, v in enumerate(run.victims_true):
            st = run.victim_status[k] if k < len(run.victim_status) else ""
            ok = st != "unfound"
            ax.plot(
                v[0],
                v[1],
                "*",
                ms=14,
                color="limegreen" if st.startswith("reached") else ("orange" if ok else "red"),
                mec="k",
                zorder=7,
            )
            name = run.victim_names[k] if k < len(run.victim_names) else f"victim {k}"
            ax.annotate(
                f"{name}: {st}", v[:2], fontsize=6, xytext=(5, -8), textcoords="offset points", zorder=8
            )
        reports = np.array([r[1:] for r in run.victim_reports()]).reshape(-1, 2)
        if len(reports):
            ax.scatter(
                reports[:, 0], reports[:, 1], marker="x", s=40, c="red", label="victim reports", zorder=7
            )
        ax.set(
            xlabel="x [m]",
            ylabel="y [m]",
            title="trajectories, map and scenery (stars: victims; red missed)",
            aspect="equal",
        )
        ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        save(fig, "trajectories.png")
    return written
