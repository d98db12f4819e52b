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
from coopsim.record import APPLICATION_ID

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
class RunRecording:
    path: Path
    robots: list[str] = field(default_factory=list)
    #: robot -> quantity ("x", "y", "yaw", "x_est", ...) -> series
    poses: dict[str, dict[str, Series]] = field(default_factory=dict)
    #: robot -> state id -> posterior series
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
    n_images: int = 0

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


def _scalars(rb) -> np.ndarray:
    return np.array(
        [row[0] if row else np.nan for row in rb.column("Scalars:scalars").to_pylist()], dtype=float
    )


def _tensor(cell) -> np.ndarray:
    return np.asarray(cell["buffer"], dtype=float).reshape([int(d) for d in cell["shape"]])


def read_recording(path: str | Path) -> RunRecording:
    """Read a coopsim recording; raises :class:`RecordingError` on a missing, corrupt or foreign file."""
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
    out = RunRecording(path=path)
    last_link_step: dict[tuple[str, str], int] = {}
    link_parts: dict[str, dict[str, np.ndarray]] = defaultdict(dict)
    try:
        chunks = reader.stream(store=store).to_chunks()
    except Exception as exc:
        raise RecordingError(f"{path}: corrupt recording ({exc})") from None
    for ch in chunks:
        ep = ch.entity_path
        parts = ep.strip("/").split("/")
        rb = ch.to_record_batch()
        names = rb.schema.names
        if ep == "/world/victims" and "Points3D:positions" in names:
            out.victims_true = np.asarray(rb.column("Points3D:positions").to_pylist()[0], dtype=float)
            continue
        if ep == "/events" and "TextLog:text" in names:
            t, _ = _times(rb)
            out.events.extend(
                (float(ti), row[0]) for ti, row in zip(t, rb.column("TextLog:text").to_pylist(), strict=True)
            )
            continue
        if "EncodedImage:blob" in names:
            out.n_images += rb.num_rows
            continue
        t, s = _times(rb)
        if parts[:1] == ["robots"] and len(parts) == 4 and parts[2] == "pose":
            robot, q = parts[1], parts[3]
            d = out.poses.setdefault(robot, {})
            d[q] = _merge(d.get(q), t, s, _scalars(rb))
        elif parts[:1] == ["robots"] and len(parts) == 3 and parts[2] == "state":
            out.membership[parts[1]] = _merge(out.membership.get(parts[1]), t, s, _scalars(rb))
        elif parts[:1] == ["posterior"] and len(parts) == 3 and parts[2].startswith("s"):
            d = out.posteriors.setdefault(parts[1], {})
            sid = int(parts[2][1:])
            d[sid] = _merge(d.get(sid), t, s, _scalars(rb))
        elif ep == "/map/n_states":
            out.n_states = _merge(out.n_states, t, s, _scalars(rb))
        elif parts[:1] == ["map"] and len(parts) == 3 and parts[2] in ("A", "theta", "state_ids"):
            kind, what = parts[1], parts[2]
            cells = rb.column("Tensor:data").to_pylist()
            i = int(np.argmax(s)) if len(s) else 0
            if len(cells) and s[i] >= last_link_step.get((kind, what), -1):
                last_link_step[(kind, what)] = int(s[i])
                link_parts[kind][what] = _tensor(cells[i][0])
        elif parts[:1] == ["map"] and len(parts) == 3 and parts[2] == "graph":
            out.graph_versions[parts[1]] = out.graph_versions.get(parts[1], 0) + rb.num_rows
    for kind, d in link_parts.items():
        if {"A", "theta", "state_ids"} <= d.keys():
            out.links[kind] = (d["state_ids"].astype(np.int64), d["A"], d["theta"])
    for robot, d in out.poses.items():
        out.poses[robot] = {q: _sorted(sr) for q, sr in d.items()}
    for robot, d in out.posteriors.items():
        out.posteriors[robot] = {sid: _sorted(sr) for sid, sr in d.items()}
    out.membership = {r: _sorted(sr) for r, sr in out.membership.items()}
    if out.n_states is not None:
        out.n_states = _sorted(out.n_states)
    out.events.sort(key=lambda e: e[0])
    out.robots = sorted(set(out.poses) | set(out.posteriors))
    return out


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
            f"links ({kind}): {len(ids)} states, {int(np.sum((A > 0.02) & ~np.eye(len(ids), dtype=bool)))}"
            " links above 0.02"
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
    lines.append(f"ended: {run.ended or 'unknown (no end event)'}")
    for _t, reason in run.failures():
        lines.append(f"mission FAILED: {reason}")
    lines.append(f"camera frames: {run.n_images}")
    counts: dict[str, int] = defaultdict(int)
    for _t, txt in run.events:
        counts[txt.split("]", 1)[0].lstrip("[")] += 1
    lines.append("events: " + (", ".join(f"{k} {v}" for k, v in sorted(counts.items())) or "none"))
    return "\n".join(lines)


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
        post = run.posteriors.get(r, {})
        fig, ax = plt.subplots(figsize=(9, 3.5))
        for sid, sr in sorted(post.items()):
            ax.plot(sr.t, sr.v, lw=1, label=f"s{sid}")
        ax.set(
            xlabel="sim time [s]",
            ylabel="P(q_t = s | O)",
            title=f"localization posterior — {r}",
            ylim=(-0.02, 1.02),
        )
        if 0 < len(post) <= 20:
            ax.legend(ncol=min(len(post), 10), fontsize=7, loc="upper right")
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
        fig, ax = plt.subplots(figsize=(6, 6))
        for r in run.robots:
            d = run.poses.get(r, {})
            if "x" in d:
                ax.plot(d["x"].v, d["y"].v, lw=1.2, label=f"{r} truth")
            if "x_est" in d:
                ax.plot(d["x_est"].v, d["y_est"].v, lw=0.8, ls="--", label=f"{r} estimate")
        if len(run.victims_true):
            ax.scatter(
                run.victims_true[:, 0], run.victims_true[:, 1], marker="*", s=120, c="orange", label="victims"
            )
        reports = np.array([r[1:] for r in run.victim_reports()]).reshape(-1, 2)
        if len(reports):
            ax.scatter(reports[:, 0], reports[:, 1], marker="x", s=40, c="red", label="victim reports")
        ax.set(xlabel="x [m]", ylabel="y [m]", title="trajectories", aspect="equal")
        ax.legend(fontsize=7)
        save(fig, "trajectories.png")
    return written
