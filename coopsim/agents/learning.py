"""The learning phase (thesis 5.5): which features a robot maps with, and how they are standardised.

A cold-started robot keeps the raw data of its first ``learn_s`` seconds (random exploration on the
ground, the coverage pattern in the air). At the end, :func:`learn_robot_model` extracts every
candidate group its sensors allow (:func:`candidate_extractors`), learns the bases that need learning
(PCA of the H-S histogram (5.20)-(5.21), sub-image PCA/ICA), and picks the groups the map uses:

1. **Place signal.** A group describes places only if it changes *slowly* along the trajectory: the
   lag-1 autocorrelation of its first principal component over the learning-phase sequence must
   reach ``min_autocorr`` (0.6). (The mean over the dimensions, used before, let the noisy trailing
   components of the camera's H-S projection pull ``cam.hspca`` under the bar in some 40-s learning
   phases, while a mixture on that group is the best ground place descriptor measured, below.)
   Sensor noise has none (the ATRV-Jr's IMU roll on the flat earthquake site: 0.02; pitch 0.11), a
   place descriptor has a lot (laser free area 0.99, the blimp's down-camera hue 0.87). This is the
   thesis's "drop groups with no spread" with the spread measured against the tick-to-tick noise,
   not against zero — the correlation selection below would otherwise prefer pure noise, which is
   uncorrelated with everything.
2. **Fixed length.** Every dimension of the group must be present in ``min_present`` (90 %) of the
   learning rows, and the group must not change length by construction: the (5.19) Gaussians and
   the (5.20) regions do (a third hue component exists in 2 % of the earthquake images; a 40-s
   window where the saturation Gaussians happen to keep their length says nothing of the next),
   which the missing-data EM sees as another missingness pattern per image, so they are dropped
   unless ``mission.features`` names them (``FeatureExtractor.fixed_length``).
3. **Within range.** A range group (the free area of the laser or the sonars, the panoramic ring) says
   nothing about *where* the robot is when its beams read "nothing within range" almost always: more
   than ``max_saturation`` (90 %) of the learning phase's beams at the group's clip range — the
   ATRV-Jr's 5 m sonars on an open outdoor site, and so the 5 m ring (each run's learning log line
   gives every group's ``saturation``; the laser's 30 m keeps far fewer out of range). Measured on
   600 s / 900 s of the ATRV-Jr's own oracle-driven data (``docs/features.md``, "Which ground
   features describe places"; ``python -m coopsim.experiments.ground_features``), a mixture fitted
   on laser + sonar free area reaches place purity 0.67 / 0.60 (earthquake / river), on laser free
   area + ``cam.hspca`` 0.82 / 0.84, on ``cam.hspca`` alone 0.84 / 0.86. The correlation selection
   below only avoids redundancy, and it kept laser + sonar because a saturated group correlates
   with nothing.
4. **Correlation selection** (5.22)-(5.26) among the rest: the ``lc`` least correlated groups
   (:func:`coopsim.features.select_features`, normalised correlation coefficients).

The **ground-surface colour** (``surface``, :mod:`coopsim.features.surface`) is kept for both kinds
outside these rules' ``lc`` count whenever the camera delivers it: it is the one group both kinds
observe (route (b) of DESIGN.md 3), with one fixed scale for every robot
(:func:`surface_standardizer`), so ground and air rows of one place can meet in one state.

GPS is **not** a state feature by default (6.1: "the selected features do not contain metric
information of the robot's position"; B.3): it serves the EKF, the behaviours, the co-observation
join on the server and the plots. ``mission.features`` naming ``"gps"`` gives the documented
``hybrid`` map (GPS dims with a fixed site-wide scale beside the appearance groups). Orientation
(compass heading, IMU yaw) is left out of the default candidates: a place's state must not depend on
the way the robot faces it (6.1, 7.2); ``mission.features`` can still name ``imu.yaw``.

A warm-started robot (``mission.start = "warm"``) takes the model stored with the map instead
(:func:`warm_feature_model`).
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from coopsim.agents.base import laser_scan
from coopsim.errors import CoopsimError
from coopsim.features import (
    DOWN_CENTRE,
    GROUND_BAND,
    SURFACE_CENTRE,
    SURFACE_SCALE,
    FeatureExtractor,
    FeatureModel,
    FeatureSpace,
    FreeArea,
    FreeAreaConfig,
    GPSPosition,
    GroundSurface,
    HistogramConfig,
    HueHistogram,
    SaturationHistogram,
    SelectionConfig,
    Standardizer,
    inertial_extractors,
    learn_feature_model,
)
from coopsim.features.hs_projection import HSHistogramProjection, HSProjectionConfig
from coopsim.features.ring import RingFreeArea
from coopsim.scenario import Scenario
from coopsim.topo import TopologicalMap

__all__ = [
    "GPS_DIMS",
    "LearningConfig",
    "surface_standardizer",
    "candidate_extractors",
    "check_feature_selectors",
    "global_feature_names",
    "gps_standardization",
    "gps_standardizer",
    "learn_robot_model",
    "place_signal",
    "raw_inputs",
    "warm_feature_model",
]

log = logging.getLogger(__name__)

GPS_DIMS = ("gps.x", "gps.y")
#: histogram parameterisation (5.19) on 36 bins (10° of hue), fitted on the histogram only with at most
#: 15 EM iterations: ~2.5 ms per image instead of ~7 ms (the per-pixel refinement moves the means by a
#: fraction of a bin)
_HIST = HistogramConfig(n_bins=36, refine_iter=0, max_iter=15)
_HSPCA = HSProjectionConfig(hue_bins=12, sat_bins=4, k_comp=6)
#: bases (PCA of the H-S histogram, sub-image PCA/ICA) are fitted on at most this many samples, evenly strided
_MAX_FIT_SAMPLES = 200


@dataclass(frozen=True)
class LearningConfig:
    """Parameters of the learning phase (5.5).

    lc: groups kept by the correlation selection (5.22)-(5.26), per robot.
    min_autocorr: a group is a place descriptor only if its mean lag-1 autocorrelation along the
        learning-phase sequence reaches this (see the module docstring).
    min_present: share of learning rows in which every dimension of a group must be present.
    max_saturation: a range group is dropped when more than this share of its learning-phase beams
        read its clip range (:func:`range_saturation`).
    shared_surface: keep the ground-surface colour (``surface``), the group both kinds observe, outside
        the ``lc`` count; False is the ablation (each kind maps with its own groups only).
    """

    lc: int = 2
    min_autocorr: float = 0.6
    min_present: float = 0.9
    max_saturation: float = 0.9
    shared_surface: bool = True

    def __post_init__(self) -> None:
        if (
            self.lc < 1
            or not 0.0 <= self.min_autocorr < 1.0
            or not 0.0 < self.min_present <= 1.0
            or not 0.0 < self.max_saturation <= 1.0
        ):
            raise CoopsimError(
                "LearningConfig: lc >= 1, min_autocorr in [0, 1), min_present and max_saturation in (0, 1]"
            )


def candidate_extractors(kind: str) -> list[FeatureExtractor]:
    """Every feature group a robot kind can produce, before selection.

    ``gps`` (first; the filtered position, only in a ``hybrid`` map); the ATRV-Jr's laser and sonar
    free area (6.1) and the orientation-invariant panoramic ring of both (``ring.free_area``); its
    camera's H-S histogram projection (``cam.hspca``, (5.20)-(5.21)) and (5.19) hue/saturation
    Gaussians; the blimp's down-camera projection and Gaussians; IMU roll and pitch as (sin, cos)
    (the ramps of 6.2). ``imu.yaw`` (heading) is a candidate only when ``mission.features`` names it.
    """
    out: list[FeatureExtractor] = [GPSPosition()]
    if kind == "atrv_jr":
        out += [
            GroundSurface(GROUND_BAND, source="cam"),
            FreeArea(FreeAreaConfig(max_range=30.0), "laser"),
            FreeArea(FreeAreaConfig(max_range=5.0), "sonar"),
            RingFreeArea(),
            HSHistogramProjection(_HSPCA, "cam"),
            HSHistogramProjection(_HSPCA, "pano", source="pano_cam"),
            HueHistogram(_HIST, "cam"),
            SaturationHistogram(_HIST, "cam"),
        ]
    elif kind == "blimp":
        out += [
            GroundSurface(DOWN_CENTRE, source="down_cam"),
            HSHistogramProjection(_HSPCA, "down_cam"),
            HueHistogram(_HIST, "down_cam"),
            SaturationHistogram(_HIST, "down_cam"),
        ]
    out += list(inertial_extractors("imu", "imu"))
    return out


def _default_candidate(ext: FeatureExtractor) -> bool:
    return ext.name not in ("gps", "imu.yaw")


def selected(ext: FeatureExtractor, selectors: Sequence[str]) -> bool:
    """Does ``mission.features`` (a list of group names or prefixes) select this group?"""
    return any(ext.name == s or ext.name.startswith(s + ".") for s in selectors)


def check_feature_selectors(scenario: Scenario) -> None:
    """Every entry of ``mission.features`` must name a candidate group (or a prefix of some) of at least
    one of the scenario's robot kinds; CoopsimError naming ``mission.features`` otherwise."""
    selectors = scenario.mission.features or ()
    kinds = dict.fromkeys(r.kind for r in scenario.robots)
    exts = [e for k in kinds for e in candidate_extractors(k)]
    bad = [s for s in selectors if not any(selected(e, [s]) for e in exts)]
    if bad:
        raise CoopsimError(
            f"mission.features: {bad} select no feature group of this team ({', '.join(kinds)}); "
            f"groups: {sorted({e.name for e in exts})}"
        )


def global_feature_names(scenario: Scenario) -> tuple[str, ...]:
    """The mapping server's global feature space: every candidate dimension of the scenario's robot
    kinds, in a fixed order (the server maps only the dimensions robots actually send)."""
    names: list[str] = []
    for kind in dict.fromkeys(r.kind for r in scenario.robots):
        for ext in candidate_extractors(kind):
            names += [n for n in ext.dim_names if n not in names]
    return tuple(names)


def gps_standardization(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """(centre, scale) of the GPS dims, shared by all robots: the site centre and the standard deviation
    of a uniform distribution over the site, size/√12 per axis."""
    sx, sy = (float(v) for v in scenario.site.size)
    return np.array([sx / 2, sy / 2]), np.array([sx, sy]) / math.sqrt(12.0)


def gps_standardizer(scenario: Scenario, n_obs: int = 0) -> Standardizer:
    """Standardizer of the GPS dims with the site-wide :func:`gps_standardization`."""
    centre, scale = gps_standardization(scenario)
    return Standardizer(GPS_DIMS, centre, scale, np.zeros(2, bool), np.zeros(2, bool), np.full(2, n_obs))


def surface_standardizer(n_obs: int = 0) -> Standardizer:
    """Standardizer of the ``surface`` dims with the fixed scale every robot shares
    (:data:`~coopsim.features.SURFACE_SCALE`): the same colour must standardise to the same value
    for the ATRV-Jr and the blimp, or the shared dimensions would not be shared."""
    n = len(SURFACE_SCALE)
    names = GroundSurface().dim_names
    return Standardizer(
        names,
        SURFACE_CENTRE.copy(),
        SURFACE_SCALE.copy(),
        np.zeros(n, bool),
        np.zeros(n, bool),
        np.full(n, n_obs),
    )


def _lag1(col: np.ndarray) -> float:
    a, b = col[:-1], col[1:]
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3 or np.std(a[ok]) < 1e-12 or np.std(b[ok]) < 1e-12:
        return 0.0
    return float(np.corrcoef(a[ok], b[ok])[0, 1])


def place_signal(x: np.ndarray) -> float:
    """Lag-1 autocorrelation of the group's main direction of variation along x (T, d) — rows in time
    order: the first principal component of the standardised dimensions (over the rows with every
    dimension present; the others are skipped as NaN), so that a group is judged by what the mapping
    EM mostly separates on, not diluted by its weak trailing components (the 5th and 6th of a PCA
    projection). A group without spread counts 0; one dimension is its own component."""
    x = np.asarray(x, dtype=float).reshape(len(x), -1)
    full = np.all(np.isfinite(x), axis=1)
    if full.sum() < 3:
        return 0.0
    z = x[full]
    sd = z.std(axis=0)
    live = sd > 1e-12
    if not live.any():
        return 0.0
    z = (z[:, live] - z[:, live].mean(axis=0)) / sd[live]
    w = np.linalg.svd(z, full_matrices=False)[2][0]
    pc1 = np.full(len(x), np.nan)
    pc1[full] = z @ w
    return _lag1(pc1)


def range_saturation(ext: FeatureExtractor, samples: Sequence[Mapping[str, Any]]) -> float | None:
    """Share of a range group's beams, over the learning samples, that read its clip range or more
    ("nothing within range"; NaN readings skipped); None for groups that are not range groups (or
    saw no beam). The free area reads one sensor (``ext.source``); the panoramic ring every range
    sensor it combines, each clipped to the ring's common range."""
    if isinstance(ext, FreeArea):
        sources, clip = [ext.source], float(ext.config.max_range)
    elif isinstance(ext, RingFreeArea):
        sources, clip = [ext.config.laser_source, ext.config.sonar_source], float(ext.config.max_range)
    else:
        return None
    hits = total = 0
    for s in samples:
        for src in sources:
            scan = s.get(src)
            if scan is None:
                continue
            r = np.asarray(scan[0], dtype=float)
            r = r[~np.isnan(r)]
            hits += int(np.count_nonzero(r >= clip))
            total += int(r.size)
    return hits / total if total else None


def _concat(parts: Sequence[Standardizer]) -> Standardizer:
    return Standardizer(
        tuple(nm for p in parts for nm in p.names),
        np.concatenate([p.mean for p in parts]),
        np.concatenate([p.scale for p in parts]),
        np.concatenate([p.zero_spread for p in parts]),
        np.concatenate([p.unobserved for p in parts]),
        np.concatenate([p.n_obs for p in parts]),
    )


def learn_robot_model(
    samples: Sequence[Mapping[str, Any]], kind: str, scenario: Scenario, config: LearningConfig | None = None
) -> tuple[FeatureModel, dict[str, Any]]:
    """The learning phase (5.5) of one robot: its feature model from its learning-phase raw samples
    (in time order). Returns (model, info) — info records every group's place signal, presence and
    why it was kept or dropped (for the report and the log). Raises CoopsimError when nothing is
    left to map with."""
    cfg = config if config is not None else LearningConfig()
    selectors = scenario.mission.features
    cands = candidate_extractors(kind)
    if selectors:
        pool = [e for e in cands if selected(e, selectors)]
    else:
        pool = [e for e in cands if _default_candidate(e)]
        if any(s.get("pano_cam") is not None for s in samples):
            # the panorama's projection supersedes the forward view's (docs/features.md, "Panoramic
            # view": held-out place accuracy 0.86 against 0.47 at random points of the earthquake site)
            pool = [e for e in pool if e.name != "cam.hspca"]
    use_gps = any(e.name == "gps" for e in pool)
    surface = next((e for e in pool if isinstance(e, GroundSurface)), None)
    if surface is not None and not selectors and not cfg.shared_surface:
        pool, surface = [e for e in pool if e is not surface], None
    pool = [e for e in pool if e.name != "gps" and e is not surface]
    info: dict[str, Any] = {"kind": kind, "groups": {}, "selected": [], "hybrid": use_gps}
    if surface is not None:
        xs = np.stack([surface(surface.read(s)) for s in samples]) if samples else np.zeros((0, surface.dim))
        present = float(np.isfinite(xs).mean(axis=0).min()) if len(xs) else 0.0
        info["groups"][surface.name] = {
            "present": round(present, 3),
            "place_signal": round(place_signal(xs), 3) if len(xs) else 0.0,
            "shared": True,
        }
        if not selectors and present < cfg.min_present:
            info["groups"][surface.name]["dropped"] = (
                f"present in {present:.0%} of rows < {cfg.min_present:.0%}"
            )
            surface = None
    chosen: list[FeatureExtractor] = []
    st_other: Standardizer | None = None
    if pool:
        for ext in pool:  # learn the bases first (PCA of the H-S histogram, sub-image PCA/ICA)
            fit = getattr(ext, "fit", None)
            if callable(fit):
                data = [ext.read(s) for s in samples if ext.read(s) is not None]
                stride = max(1, math.ceil(len(data) / _MAX_FIT_SAMPLES))  # as learn_feature_model does
                try:
                    fit(data[::stride])
                except (ValueError, CoopsimError) as exc:
                    info["groups"][ext.name] = {"dropped": f"basis not learnable: {exc}"}
        pool = [e for e in pool if "dropped" not in info["groups"].get(e.name, {})]
        space = FeatureSpace(pool)
        x = np.stack([space.extract(s) for s in samples]) if samples else np.zeros((0, space.dim))
        keep: list[FeatureExtractor] = []
        for ext in pool:
            cols = space.indices(ext.dim_names)
            xg = x[:, cols]
            present = float(np.isfinite(xg).mean(axis=0).min()) if len(xg) else 0.0
            signal = place_signal(xg) if len(xg) else 0.0
            entry = {"present": round(present, 3), "place_signal": round(signal, 3)}
            saturation = range_saturation(ext, samples)
            if saturation is not None:
                entry["saturation"] = round(saturation, 3)
            if not selectors and not getattr(ext, "fixed_length", True):
                entry["dropped"] = "changes length with the scene"
            elif not selectors and present < cfg.min_present:
                entry["dropped"] = f"present in {present:.0%} of rows < {cfg.min_present:.0%}"
            elif not selectors and signal < cfg.min_autocorr:
                entry["dropped"] = f"place signal {signal:.2f} < {cfg.min_autocorr}"
            elif not selectors and saturation is not None and saturation > cfg.max_saturation:
                entry["dropped"] = f"{saturation:.0%} of the beams out of range > {cfg.max_saturation:.0%}"
            else:
                keep.append(ext)
            info["groups"][ext.name] = entry
        if keep:
            lc = len(keep) if selectors else min(cfg.lc, len(keep))
            try:
                m, res = learn_feature_model(samples, keep, SelectionConfig(lc=lc), fit_bases=False)
                chosen, st_other = list(m.space.extractors), m.standardizer
                info["selected"] = list(res.selected)
            except (ValueError, CoopsimError) as exc:  # too few samples, or no group with spread
                log.warning("%s learning phase: feature selection failed (%s)", kind, exc)
    if not chosen and not use_gps and surface is None:
        raise CoopsimError(
            f"learning phase of a {kind}: no feature group describes places "
            f"({ {g: e.get('dropped', 'kept') for g, e in info['groups'].items()} }); "
            "name groups with mission.features"
        )
    parts = [st_other] if st_other is not None else []
    if use_gps:
        parts.insert(0, gps_standardizer(scenario, len(samples)))
    if surface is not None:
        parts.append(surface_standardizer(len(samples)))
        info["selected"] = [*info["selected"], surface.name]
    extractors = ([GPSPosition()] if use_gps else []) + chosen + ([surface] if surface is not None else [])
    model = FeatureModel(FeatureSpace(extractors), _concat(parts))
    log.info("%s learning phase: map features %s (%s)", kind, list(model.names), info["groups"])
    return model, info


def warm_feature_model(topo_map: TopologicalMap, robot: str, kind: str, scenario: Scenario) -> FeatureModel:
    """The feature model a robot warm-starting on ``topo_map`` extracts with (5.5): its own entry of
    the map's ``metadata["feature_models"]`` (written by ``coopsim run``, docs/map-format.md), else the
    first entry of its kind, else — when the map has the GPS dims — the GPS group with the site-wide
    scale (the whole model of a GPS-only map). Raises ValueError otherwise."""
    models = topo_map.metadata.get("feature_models", {})
    if not isinstance(models, dict):
        raise ValueError("metadata.feature_models must be an object")
    entry = models.get(robot)
    if not (isinstance(entry, dict) and entry.get("kind") == kind):
        entry = next((e for e in models.values() if isinstance(e, dict) and e.get("kind") == kind), None)
    if entry is not None:
        try:
            return FeatureModel.from_dict(entry["model"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"metadata.feature_models: bad model for {kind}: {exc}") from None
    if all(n in topo_map.feature_names for n in GPS_DIMS):
        return FeatureModel(FeatureSpace([GPSPosition()]), gps_standardizer(scenario))
    raise ValueError(
        f"no feature model for robot kind {kind!r} in the map's metadata and no GPS dims to fall back on "
        "(write warm-start maps with `coopsim run --out DIR`: DIR/map.topomap)"
    )


@functools.cache
def _sonar_angles() -> np.ndarray:
    from coopsim.world.specs import atrv_sonar_ring

    return np.array([m.yaw for m in atrv_sonar_ring()])


def raw_inputs(obs: Mapping[str, Any], pose: Sequence[float]) -> dict[str, Any]:
    """The raw-data mapping (source → raw) the extractors read from one observation dict."""
    raw: dict[str, Any] = {"gps": np.asarray(pose, dtype=float)[:2]}
    r, a = laser_scan(obs)
    if r is not None:
        raw["laser"] = (r, a)
    if obs.get("sonar"):
        rs = np.asarray(obs["sonar"]["ranges"], dtype=float)
        if len(rs) == len(_sonar_angles()):
            raw["sonar"] = (rs, _sonar_angles())
    if obs.get("imu"):
        raw["imu"] = np.asarray(obs["imu"]["rpy"], dtype=float)
    if obs.get("camera"):
        raw["cam"] = obs["camera"]["image"]
    if obs.get("down_camera"):
        raw["down_cam"] = obs["down_camera"]["image"]
    if obs.get("pano_camera"):
        raw["pano_cam"] = obs["pano_camera"]["image"]
    return raw
