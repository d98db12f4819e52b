"""Issue 14: low-poly robot visuals, per-camera culling of robots outside the frustum (same images),
renderer selection (EGL / TinyRenderer fallback)."""

from __future__ import annotations

import copy
import logging
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from coopsim.env import parallel_env
from coopsim.resources import robot_urdf, scenario_path
from coopsim.scenario import load
from coopsim.scenario.io import ScenarioError, from_dict, loads, to_dict
from coopsim.world import sensors as S
from coopsim.world.world import World, urdf_fixed_frames


def _team(n: int, seed: int = 3):
    d = to_dict(load(scenario_path("earthquake")))
    rng = np.random.default_rng(seed)
    kinds = d["robots"]
    d["robots"] = [copy.deepcopy(kinds[k % 2]) | {"name": f"r{k}"} for k in range(n)]
    W, H = d["site"]["size"]
    for _ in range(200):
        for r in d["robots"]:
            r["start"]["x"], r["start"]["y"] = float(rng.uniform(4, W - 4)), float(rng.uniform(4, H - 4))
        try:
            return from_dict(d, source="team")
        except ScenarioError:
            continue
    raise AssertionError("no start points")


def _images(sc, cull: bool, ticks: int, monkeypatch) -> tuple[list[dict], int]:
    monkeypatch.setattr(S, "RENDER_CULLING", cull)
    env = parallel_env(sc, seed=0)
    hidden = 0
    try:
        env.reset()
        act = {
            "atrvjr": np.array([0.6, 0.2, 0.0], np.float32),
            "blimp": np.array([0.3, 0.2, 0.2], np.float32),
        }
        out = []
        for _ in range(ticks):
            obs, *_ = env.step({a: act[a.split("_")[0]] for a in env.agents})
            out.append(
                {(a, k): o[k]["image"] for a, o in obs.items() for k in ("camera", "down_camera") if k in o}
            )
            hidden += sum(b.hidden for b in S._CULLERS[env.world.client].bodies.values())
    finally:
        env.close()
    return out, hidden


def test_culling_keeps_images_identical(monkeypatch):
    sc = _team(6)
    with_cull, hidden = _images(sc, True, 9, monkeypatch)
    without, hidden0 = _images(sc, False, 9, monkeypatch)
    assert hidden > 0 and hidden0 == 0  # robots were actually left out of some renders
    for a, b in zip(with_cull, without, strict=True):
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_env_frame_shows_culled_robots():
    """A render after a culled camera render (the env's rgb frame) sees every robot again."""
    with World(_team(4)) as w:
        culler = S._CULLERS[w.client]
        body = next(iter(culler.bodies))
        frames = S.FrameCache(w.client)
        eye = frames.link_frame(body, -1)[0] + np.array([0.0, 0.0, 50.0])
        culler.cull(frames, eye, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), 0.4, 0.3, 0.05, 80.0)
        assert all(b.hidden for b in culler.bodies.values())  # all below a camera looking up
        rgba = {tuple(v[7]) for v in p.getVisualShapeData(body, physicsClientId=w.client)}
        assert rgba == {(1.0, 1.0, 1.0, 0.0)}
        S.render(w.client, 8, 6, p.computeViewMatrix([0, 0, 5], [1, 0, 0], [0, 0, 1]), [1.0] * 16)
        assert not any(b.hidden for b in culler.bodies.values())
        shown = [v[7] for v in p.getVisualShapeData(body, physicsClientId=w.client)]
        assert all(c[3] == 1.0 for c in shown) and len({tuple(c) for c in shown}) > 1  # own colours back


def test_robot_visuals_low_poly_frames_kept():
    for name in ("atrv_jr", "blimp"):
        path = robot_urdf(name)
        root = ET.parse(path).getroot()
        for vis in root.iter("visual"):
            g = vis.find("geometry")[0]
            if g.tag == "box":
                size = max(float(v) for v in g.get("size").split())
            elif g.tag == "cylinder":
                size = max(2 * float(g.get("radius")), float(g.get("length")))
            else:
                size = 2 * float(g.get("radius"))
            assert size >= 0.05, f"{path}: sub-pixel visual {ET.tostring(g).decode()}"
            assert g.tag != "cylinder" or float(g.get("radius")) >= 0.05  # no thin tessellated cylinders
        frames = urdf_fixed_frames(path)
        if name == "atrv_jr":
            assert all(f"sonar_{k}" in frames for k in range(17)) and "laser" in frames
            links = {ln.get("name"): ln for ln in root.iter("link")}
            assert all(links[f"sonar_{k}"].find("visual") is None for k in range(17))
            assert len(list(root.iter("collision"))) == 5  # chassis + 4 wheels


def test_select_renderer_modes(monkeypatch, caplog):
    assert not S.gpu_present(["/nonexistent/gpu"])
    cid = p.connect(p.DIRECT)
    try:
        assert S.select_renderer(cid, "tiny") == p.ER_TINY_RENDERER == S.renderer_for(cid)
        monkeypatch.setattr(S, "gpu_present", lambda devices=S.GPU_DEVICES: False)
        assert S.select_renderer(cid, "auto") == p.ER_TINY_RENDERER
        monkeypatch.setenv(S.RENDERER_ENV, "cuda")
        with pytest.raises(ValueError, match="COOPSIM_RENDERER"):
            S.select_renderer(cid)
        monkeypatch.delenv(S.RENDERER_ENV)
        assert S.select_renderer(cid) == p.ER_TINY_RENDERER  # the default
        monkeypatch.setattr(S, "_load_egl", lambda client: False)
        monkeypatch.setattr(S, "gpu_present", lambda devices=S.GPU_DEVICES: True)
        with caplog.at_level(logging.WARNING, logger="coopsim.world.sensors"):
            assert S.select_renderer(cid, "auto") == p.ER_TINY_RENDERER  # GPU but no plugin: fallback
        assert "EGL renderer unavailable" in caplog.text
        monkeypatch.setattr(S, "_load_egl", lambda client: True)
        assert S.select_renderer(cid, "auto") == p.ER_BULLET_HARDWARE_OPENGL == S.renderer_for(cid)
    finally:
        S.unregister_client(cid)
        p.disconnect(cid)
    assert S.renderer_for(cid) == p.ER_TINY_RENDERER


def _robot_image(mode: str) -> np.ndarray:
    cid = p.connect(p.DIRECT)
    try:
        S.select_renderer(cid, mode)
        p.loadURDF(str(robot_urdf("atrv_jr")), physicsClientId=cid)
        view = p.computeViewMatrix([1.5, 0.0, 0.8], [0, 0, 0.1], [0, 0, 1])
        proj = p.computeProjectionMatrixFOV(50, 4 / 3, 0.05, 20)
        return S.render(cid, 80, 60, view, proj)
    finally:
        S.unregister_client(cid)
        p.disconnect(cid)


def test_egl_image_same_shape_and_content_class():
    """EGL (here Mesa's software EGL when no GPU; falls back to TinyRenderer without the plugin) gives
    an image of the same shape and dtype showing the same thing: the red chassis on the background."""
    tiny, egl = _robot_image("tiny"), _robot_image("egl")
    assert tiny.shape == egl.shape == (60, 80, 3) and tiny.dtype == egl.dtype == np.uint8

    def red(img: np.ndarray) -> float:
        r, g, b = (img[..., k].astype(int) for k in range(3))
        return float(((r > 100) & (r > 2 * g) & (r > 2 * b)).mean())

    assert red(tiny) > 0.02 and red(egl) > 0.02  # the chassis, in both
    assert abs(red(tiny) - red(egl)) < 0.25 * red(tiny)  # covering the same share of the image


def test_camera_rates_per_kind_from_the_scenario():
    text = scenario_path("earthquake").read_text(encoding="utf-8")
    shared = (
        "[kind_sensors.blimp.down_camera]\nrate_hz = 0.5\n\n[kind_sensors.atrv_jr.camera]\nrate_hz = 1.0\n"
    )
    text = text.replace("# --- robots ---", shared + "\n# --- robots ---", 1)
    sc = loads(text, source="team.toml")
    ground, air = sc.robots
    assert air.sensors.down_camera.rate_hz == 0.5 and ground.sensors.camera.rate_hz == 1.0
    assert ground.sensors.camera.width == 160  # the robot's own table wins over the kind's
    assert not air.sensors.camera.enabled  # the kind's built-in defaults stay underneath
    env = parallel_env(sc, seed=0)
    env.reset()
    try:
        assert env.suites["blimp_0"].sensors["down_camera"].period == 2.0
        assert env.suites["atrvjr_0"].sensors["camera"].period == 1.0
    finally:
        env.close()
    with pytest.raises(ScenarioError, match="kind_sensors.blimp.laser: a blimp has no laser"):
        loads(text.replace("[kind_sensors.blimp.down_camera]", "[kind_sensors.blimp.laser]"), source="t.toml")


def test_cull_spheres_contain_the_robots_around_their_frame_origin():
    """The culling sphere of every robot (centred where cull() looks: the base frame origin) reaches
    every face of the robot's AABBs (each face touches the body) at poses it reaches after the start,
    and the vectorised state follows the bodies."""
    with World(_team(6)) as w:
        culler = S._CULLERS[w.client]
        acts = {"atrv_jr": np.array([1.0, 0.6]), "blimp": np.array([0.6, 0.5, 0.3])}
        for _ in range(24):
            w.step({n: acts[r.kind] for n, r in w.robots.items()})
        frames = S.FrameCache(w.client)
        for body, b in culler.bodies.items():
            origin = frames.link_frame(body, -1)[0]
            for link in range(-1, p.getNumJoints(body, physicsClientId=w.client)):
                lo, hi = p.getAABB(body, link, physicsClientId=w.client)
                assert np.all(np.asarray(hi) - origin <= b.radius) and np.all(
                    origin - np.asarray(lo) <= b.radius
                )
        eye = np.array([50.0, 40.0, 200.0])
        culler.cull(
            frames, eye, np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0]), 0.05, 0.04, 0.05, 80.0
        )
        assert all(b.hidden for b in culler.bodies.values())  # all beyond the far plane
        assert culler._hidden.all()
        culler.show_all()
        assert not any(b.hidden for b in culler.bodies.values()) and not culler._hidden.any()


def _ground_images(sc, fill: bool, ticks: int, monkeypatch, tilt: float = 0.0) -> tuple[list[dict], int]:
    """Every camera image of ``ticks`` steps with the ground fill on or off (the benchmark's own
    driver, ``benchmarks/ground_fill_check.py``, so test and benchmark compare the same images)."""
    import sys

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    sys.modules.pop("ground_fill_check", None)
    import ground_fill_check

    monkeypatch.setattr(S, "GROUND_FILL", fill)  # restored after the test whatever the driver does
    return ground_fill_check.images(sc, fill, ticks, tilt)


@pytest.mark.parametrize("tilt", [0.0, -0.9])
def test_ground_fill_keeps_images_identical(tilt, monkeypatch):
    """Down cameras (and ATRV-Jr cameras tilted down) render without the ground visual and fill what it
    shows: the images equal the full renders, on the earthquake site whose rubble is partly sunk below
    the ground, with robots driving on it."""
    sc = _team(8, seed=5)
    filled, n = _ground_images(sc, True, 17, monkeypatch, tilt)
    full, n0 = _ground_images(sc, False, 17, monkeypatch, tilt)
    assert n >= 8 and n0 == 0  # the fill served renders (the down cameras), only when switched on
    for a, b in zip(filled, full, strict=True):
        assert a.keys() == b.keys()
        for k in a:
            assert np.array_equal(a[k], b[k]), f"{k}: {(a[k] != b[k]).any(axis=2).sum()} pixels differ"


def test_ground_fill_only_when_the_ground_fills_the_view():
    with World(_team(2)) as w:
        g = S._CULLERS[w.client].ground
        assert g is not None and g.colour.dtype == np.uint8 and g.size == (100.0, 80.0)
        cam = S.Camera(S.CameraConfig(fov_deg=60.0), np.random.default_rng(0), S.Mount(-1), w.client)
        down, north = np.array([0.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0])
        assert g.covers(cam, np.array([50.0, 40.0, 12.0]), down, north)
        assert not g.covers(cam, np.array([3.0, 40.0, 12.0]), down, north)  # the view leaves the site
        assert not g.covers(cam, np.array([50.0, 40.0, 100.0]), down, north)  # beyond the far plane
        fwd = np.array([1.0, 0.0, 0.0])
        assert not g.covers(cam, np.array([50.0, 40.0, 0.6]), fwd, np.array([0.0, 0.0, 1.0]))  # sky
