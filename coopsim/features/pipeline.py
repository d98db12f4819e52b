"""Learning phase in one call (5.5): learn bases, extract, select the lc least correlated groups,
fix the standardisation; and a serialisable :class:`FeatureModel` that ships with the map.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from coopsim.features.base import FeatureError, FeatureExtractor, FeatureSpace
from coopsim.features.hs_projection import HSHistogramProjection
from coopsim.features.inertial import AngleConfig, AngleFeature, GPSConfig, GPSPosition, ScalarFeature
from coopsim.features.laser import FreeArea, FreeAreaConfig
from coopsim.features.ring import RingConfig, RingFreeArea, RingShape
from coopsim.features.selection import SelectionConfig, SelectionResult, select_features
from coopsim.features.standardize import Standardizer
from coopsim.features.subspace import SubImageProjection
from coopsim.features.surface import GroundSurface, SurfaceConfig
from coopsim.features.vision import (
    HistogramConfig,
    HS2DConfig,
    HSRegions,
    HueHistogram,
    SaturationHistogram,
    VerticalEdges,
    VerticalEdgesConfig,
)

logger = logging.getLogger(__name__)

__all__ = ["extractor_to_dict", "extractor_from_dict", "FeatureModel", "learn_feature_model"]

_VERSION = 1
_SIMPLE: dict[str, tuple[type[FeatureExtractor], type]] = {
    "FreeArea": (FreeArea, FreeAreaConfig),
    "VerticalEdges": (VerticalEdges, VerticalEdgesConfig),
    "HueHistogram": (HueHistogram, HistogramConfig),
    "SaturationHistogram": (SaturationHistogram, HistogramConfig),
    "HSRegions": (HSRegions, HS2DConfig),
    "GPSPosition": (GPSPosition, GPSConfig),
    "RingFreeArea": (RingFreeArea, RingConfig),
    "RingShape": (RingShape, RingConfig),
    "GroundSurface": (GroundSurface, SurfaceConfig),
}


def _listify(v: Any) -> Any:
    return [_listify(x) for x in v] if isinstance(v, (tuple, list)) else v


def _tuplify(v: Any) -> Any:
    return tuple(_tuplify(x) for x in v) if isinstance(v, (tuple, list)) else v


def _cfg_dict(cfg: Any) -> dict[str, Any]:
    return {k: _listify(v) for k, v in asdict(cfg).items()}


def _cfg_from(cls: type, d: Mapping[str, Any]) -> Any:
    fields = cls.__dataclass_fields__
    unknown = set(d) - set(fields)
    if unknown:
        raise FeatureError(f"{cls.__name__}: unknown config fields {sorted(unknown)}")
    return cls(**{k: _tuplify(v) for k, v in d.items()})


def extractor_to_dict(ext: FeatureExtractor) -> dict[str, Any]:
    """JSON-able description of an extractor (type, prefix, source, config, learned state)."""
    t = type(ext).__name__
    if isinstance(ext, (SubImageProjection, HSHistogramProjection)):
        return {"type": t, **ext.to_dict()}
    d: dict[str, Any] = {"type": t, "prefix": ext.prefix, "source": ext.source}
    if isinstance(ext, AngleFeature):
        d.update(kind=ext.kind, config=_cfg_dict(ext.config))
    elif isinstance(ext, ScalarFeature):
        d.update(kind=ext.kind, index=ext.index)
    elif t in _SIMPLE:
        d["config"] = _cfg_dict(ext.config)
    else:
        raise FeatureError(f"extractor type {t} is not serialisable")
    return d


def extractor_from_dict(d: Mapping[str, Any]) -> FeatureExtractor:
    """Inverse of :func:`extractor_to_dict`; unknown types or fields raise ``ValueError``."""
    t = d.get("type")
    try:
        if t == "SubImageProjection":
            return SubImageProjection.from_dict(d)
        if t == "HSHistogramProjection":
            return HSHistogramProjection.from_dict(d)
        if t == "AngleFeature":
            return AngleFeature(d["kind"], _cfg_from(AngleConfig, d["config"]), d["prefix"], d["source"])
        if t == "ScalarFeature":
            return ScalarFeature(d["prefix"], d["kind"], d.get("index"), d["source"])
        if t in _SIMPLE:
            cls, cfg_cls = _SIMPLE[t]
            return cls(_cfg_from(cfg_cls, d["config"]), d["prefix"], d["source"])  # type: ignore[call-arg]
    except KeyError as exc:
        raise FeatureError(f"extractor {t}: missing field {exc}") from None
    raise FeatureError(f"unknown extractor type {t!r}")


@dataclass
class FeatureModel:
    """The selected feature groups and their fixed standardisation: ``z_t = S(FE(r_t))``.

    ``space`` holds only the selected groups (with learned bases); ``standardizer`` covers exactly
    ``space.names``. Serialise with :meth:`to_dict` (JSON-able) and ship it with the map.
    """

    space: FeatureSpace
    standardizer: Standardizer
    _memo: dict[int, tuple[tuple[Any, ...], np.ndarray]] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )
    """per image extractor: (its last input image's dtype, shape and bytes, its output)"""

    def __post_init__(self) -> None:
        if tuple(self.standardizer.names) != tuple(self.space.names):
            raise FeatureError("standardizer dimensions do not match the feature space")

    @property
    def names(self) -> tuple[str, ...]:
        return self.space.names

    def extract(self, raw: Mapping[str, Any]) -> np.ndarray:
        """Feature vector in feature units (NaN = missing)."""
        return self.space.extract(raw)

    def __call__(self, raw: Mapping[str, Any]) -> np.ndarray:
        """Standardised feature vector (NaN = missing).

        An image extractor whose input image is byte for byte its last one gives its last output
        without running again (the extractors are functions of their input, and the bases of a model
        are fixed): a robot extracts at 2 Hz, its down camera renders at 1 Hz."""
        outs = {}
        for i, e in enumerate(self.space.extractors):
            r = e.read(raw)
            if type(r) is np.ndarray and r.dtype == np.uint8:
                key = (r.dtype.str, r.shape, r.tobytes())
                hit = self._memo.get(i)
                if hit is not None and hit[0] == key:
                    outs[e.name] = hit[1]
                    continue
                out = e(r)
                self._memo[i] = (key, out.copy())
            else:
                out = e(r)
            outs[e.name] = out
        return self.standardizer.transform(self.space.assemble(outs))

    def to_dict(self) -> dict[str, Any]:
        return {
            "version": _VERSION,
            "extractors": [extractor_to_dict(e) for e in self.space.extractors],
            "standardizer": self.standardizer.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> FeatureModel:
        if not isinstance(d, Mapping) or d.get("version") != _VERSION:
            raise FeatureError(f"not a feature model of version {_VERSION}")
        space = FeatureSpace(extractor_from_dict(e) for e in d["extractors"])
        return cls(space, Standardizer.from_dict(d["standardizer"]))


def learn_feature_model(
    samples: Sequence[Mapping[str, Any]],
    extractors: Sequence[FeatureExtractor],
    config: SelectionConfig | None = None,
    groups: Mapping[str, Sequence[str]] | None = None,
    max_fit_samples: int = 200,
    fit_bases: bool = True,
) -> tuple[FeatureModel, SelectionResult]:
    """Cold-start learning phase (5.5): bases, feature selection (5.22)-(5.26), standardisation.

    Args:
        samples: learning-phase raw data, one mapping ``source -> raw`` per tick (as given to
            :meth:`FeatureSpace.extract`).
        extractors: all candidate extractors. Those with a ``fit`` method (PCA/ICA) are fitted first on
            at most ``max_fit_samples`` (evenly strided) of their inputs.
        config: selection parameters (lc, method, ...).
        groups: candidate groups for selection (default: one per extractor). With merged groups, an
            extractor is kept when any group containing one of its dimensions is selected.
        fit_bases: False when the caller has already fitted the extractors' bases.

    Returns:
        (model with the selected extractors and a standardiser fitted on their learning-phase data,
        the selection result with the group correlation matrix).
    """
    if not samples:
        raise FeatureError("learning phase has no samples")
    for ext in extractors if fit_bases else ():
        fit = getattr(ext, "fit", None)
        if callable(fit):
            data = [d for d in (ext.read(s) for s in samples) if d is not None]
            if not data:
                raise FeatureError(f"{ext.name}: no learning-phase data from source {ext.source!r} to fit on")
            stride = max(1, int(np.ceil(len(data) / max_fit_samples)))
            fit(data[::stride])
    space = FeatureSpace(extractors)
    x = np.stack([space.extract(s) for s in samples])
    cand = dict(groups) if groups is not None else space.groups
    result = select_features(x, space.names, cand, config)
    chosen_dims = {d for g in result.selected for d in cand[g]}
    keep = [e.name for e in space.extractors if chosen_dims & set(e.dim_names)]
    sub = space.subspace(keep)
    st = Standardizer.fit(x[:, space.indices(sub.names)], sub.names)
    st.meta.update(selected=list(result.selected), method=result.method, n_samples=len(samples))
    logger.info("learning phase: %d samples, selected %s", len(samples), result.selected)
    return FeatureModel(sub, st), result
