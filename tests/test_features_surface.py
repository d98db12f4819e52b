"""The ground-surface colour: the feature both robot kinds observe (coopsim.features.surface)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from coopsim.agents.learning import candidate_extractors, global_feature_names, learn_robot_model
from coopsim.features import (
    DOWN_CENTRE,
    GROUND_BAND,
    FeatureError,
    GroundSurface,
    SurfaceConfig,
    extractor_from_dict,
    extractor_to_dict,
)
from coopsim.scenario import load

ASPHALT = (64, 64, 69)
GROUND = (133, 120, 102)


def _lab(rgb: tuple[int, int, int]) -> np.ndarray:
    px = np.array([[rgb]], dtype=np.float32) / 255.0
    return cv2.cvtColor(px, cv2.COLOR_RGB2Lab)[0, 0].astype(float)


def _forward_view(surface: tuple[int, int, int]) -> np.ndarray:
    """A forward camera image: sky and façades above, the surface in the bottom band, a victim-red blob
    covering a third of the band (the median must ignore it)."""
    img = np.zeros((120, 160, 3), np.uint8)
    img[:60] = (150, 180, 220)
    img[60:96] = (200, 60, 40)
    img[96:] = surface
    img[100:120, 64:80] = (255, 40, 0)
    return img


def _down_view(surface: tuple[int, int, int]) -> np.ndarray:
    img = np.full((120, 160, 3), (40, 120, 40), np.uint8)  # trees around
    img[40:80, 55:105] = surface
    return img


def test_median_lab_of_the_region_ignores_a_minority_of_other_pixels() -> None:
    fe = GroundSurface(GROUND_BAND, source="cam")
    out = fe(_forward_view(ASPHALT))
    assert out == pytest.approx(_lab(ASPHALT), abs=0.6)
    assert fe(None).shape == (3,) and np.isnan(fe(None)).all()  # no image this tick: missing


def test_both_kinds_read_the_same_values_for_the_same_surface_and_differ_between_surfaces() -> None:
    g, a = GroundSurface(GROUND_BAND, source="cam"), GroundSurface(DOWN_CENTRE, source="down_cam")
    assert g.dim_names == a.dim_names == ("surface.L", "surface.a", "surface.b")
    for colour in (ASPHALT, GROUND):
        assert g(_forward_view(colour)) == pytest.approx(a(_down_view(colour)), abs=0.6)
    assert abs(g(_forward_view(ASPHALT))[0] - g(_forward_view(GROUND))[0]) > 15.0


def test_config_is_validated_and_round_trips() -> None:
    with pytest.raises(FeatureError, match="rows"):
        SurfaceConfig(rows=(0.9, 0.8))
    with pytest.raises(FeatureError, match="cols"):
        SurfaceConfig(cols=(0.2, 1.2))
    fe = GroundSurface(DOWN_CENTRE, source="down_cam")
    back = extractor_from_dict(extractor_to_dict(fe))
    img = _down_view(GROUND)
    assert isinstance(back, GroundSurface) and back.source == "down_cam"
    assert np.array_equal(back(img), fe(img))


def test_the_surface_dims_are_one_block_of_the_server_space() -> None:
    sc = load("earthquake")
    names = global_feature_names(sc)
    assert [n for n in names if n.startswith("surface.")] == ["surface.L", "surface.a", "surface.b"]
    for kind in ("atrv_jr", "blimp"):
        assert sum(isinstance(e, GroundSurface) for e in candidate_extractors(kind)) == 1


def _samples(kind: str, n: int = 60) -> list[dict]:
    """Learning-phase raw data of one kind driving over asphalt then bare ground."""
    rng = np.random.default_rng(3)
    out = []
    ang = np.linspace(-np.pi / 2, np.pi / 2, 181)
    for k in range(n):
        colour = ASPHALT if k < n // 2 else GROUND
        if kind == "atrv_jr":
            img = _forward_view(colour)
            img[:60] = np.clip(img[:60].astype(int) + int(40 * np.sin(k / 9)), 0, 255).astype(np.uint8)
            r = 8.0 + 4 * np.sin(k / 10) + np.cos(2 * ang) + rng.normal(0, 0.05, 181)
            out.append({"cam": img, "laser": (np.clip(r, 0.2, 30.0), ang), "imu": rng.normal(0, 0.01, 3)})
        else:
            img = _down_view(colour)
            img[:20] = np.clip(img[:20].astype(int) + int(50 * np.sin(k / 7)), 0, 255).astype(np.uint8)
            out.append({"down_cam": img, "imu": rng.normal(0, 0.01, 3)})
    return out


def test_both_kinds_models_keep_the_surface_with_one_shared_standardisation() -> None:
    """The learning phase keeps ``surface`` for both kinds with the same fixed scale: the same colour
    standardises to the same value for the ATRV-Jr and the blimp (else the shared dims would not be
    shared)."""
    sc = load("earthquake")
    mg, ig = learn_robot_model(_samples("atrv_jr"), "atrv_jr", sc)
    ma, ia = learn_robot_model(_samples("blimp"), "blimp", sc)
    assert "surface" in ig["selected"] and "surface" in ia["selected"] and ig["groups"]["surface"]["shared"]
    assert not any(n.startswith("gps.") for n in mg.names + ma.names)
    zg = mg(_samples("atrv_jr")[0])
    za = ma(_samples("blimp")[0])
    sg = [mg.names.index(n) for n in ("surface.L", "surface.a", "surface.b")]
    sa = [ma.names.index(n) for n in ("surface.L", "surface.a", "surface.b")]
    assert zg[sg] == pytest.approx(za[sa], abs=0.05)
    from coopsim.agents.learning import LearningConfig

    _, off = learn_robot_model(_samples("atrv_jr"), "atrv_jr", sc, LearningConfig(shared_surface=False))
    assert "surface" not in off["selected"] and "surface" not in off["groups"]  # the ablation
    asked = learn_robot_model(_samples("atrv_jr"), "atrv_jr", _named(sc, ["laser.free_area"]))[1]
    assert asked["selected"] == ["laser.free_area"]  # mission.features not naming it: not mapped


def _named(sc, features):  # noqa: ANN001, ANN202
    from coopsim.scenario import override

    return override(sc, {"mission.features": features})
