"""Feature-selection experiment in the spirit of thesis table 6.3 (section 6.2), on synthetic images.

Extracts the five image feature types of (5.22) -- vertical edges, H/S histograms (k_hist = 3), 2-D H-S
regions (first 4 boxes), PCA and ICA of sub-images -- from a route of procedural outdoor images, computes
the group correlation table with each measure of :mod:`coopsim.features.selection`, and prints it with
the selected lc groups. Run: ``python -m coopsim.experiments.feature_selection [--n 300 --seed 0]``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from coopsim.features import (
    FeatureSpace,
    HSRegions,
    HueHistogram,
    ICAProjection,
    PCAProjection,
    SaturationHistogram,
    SelectionConfig,
    SelectionResult,
    SubImageConfig,
    VerticalEdges,
    select_features,
)
from coopsim.features.synthetic import SceneConfig, route_images

logger = logging.getLogger(__name__)

THESIS_GROUPS = ("edges", "histograms", "2Dhist", "PCA", "ICA")


@dataclass
class ExperimentData:
    space: FeatureSpace
    x: np.ndarray
    labels: np.ndarray
    groups: dict[str, tuple[str, ...]]


def build_data(
    n_images: int = 300,
    seed: int = 0,
    n_places: int = 6,
    n_train: int = 40,
    sub: SubImageConfig | None = None,
) -> ExperimentData:
    """Images of a route, PCA/ICA bases learned on ``n_train`` of them, all feature vectors extracted."""
    rng = np.random.default_rng(seed)
    images, labels = route_images(rng, n_images, n_places, SceneConfig())
    sub = sub or SubImageConfig(k_comp=6, grid=(2, 2), size=(32, 24), random_state=seed)
    train_idx = rng.choice(n_images, size=min(n_train, n_images), replace=False)
    train = [images[i] for i in train_idx]
    pca = PCAProjection(sub).fit(train)
    ica = ICAProjection(sub).fit(train)
    space = FeatureSpace([VerticalEdges(), HueHistogram(), SaturationHistogram(), HSRegions(), pca, ica])
    x = np.stack([space.extract({"cam": im}) for im in images])
    g = space.groups
    groups = {
        "edges": g["cam.edges"],
        "histograms": g["cam.hue"] + g["cam.sat"],
        "2Dhist": g["cam.hs2d"],
        "PCA": g["cam.pca"],
        "ICA": g["cam.ica"],
    }
    return ExperimentData(space, x, labels, groups)


def run(
    data: ExperimentData,
    lc: int = 2,
    methods: Sequence[str] = ("rv", "mean_abs", "cca"),
) -> dict[str, SelectionResult]:
    """Selection result per correlation measure."""
    return {
        m: select_features(data.x, data.space.names, data.groups, SelectionConfig(lc=lc, method=m))
        for m in methods
    }


def format_report(results: dict[str, SelectionResult]) -> str:
    methods = list(results)
    first = results[methods[0]]
    pairs = [
        (a, b)
        for a, b, _ in sorted(
            first.pairs(), key=lambda t: (first.groups.index(t[0]), first.groups.index(t[1]))
        )
    ]
    lines = [f"{'pair':<26}" + "".join(f"{m:>10}" for m in methods)]
    for a, b in pairs:
        lines.append(f"{a + ' & ' + b:<26}" + "".join(f"{results[m].pair(a, b):>10.3f}" for m in methods))
    for m in methods:
        lines.append(f"selected by {m} (lc={len(results[m].selected)}): {', '.join(results[m].selected)}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=300, help="number of images on the route")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--places", type=int, default=6)
    ap.add_argument("--lc", type=int, default=2)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    data = build_data(args.n, args.seed, args.places)
    sys.stdout.write(format_report(run(data, args.lc)) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
