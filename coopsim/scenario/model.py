"""Typed, immutable model of a scenario file (see docs/scenario-format.md for every field).

Conventions: SI units; the world frame is east-north-up with the origin at the south-west corner of the
site (x east, y north, z up); angles in degrees in the file, counter-clockwise from east (x axis), so
``yaw_deg = 90`` faces north. Colours are ``[r, g, b]`` in 0..1.

All models are frozen pydantic v2 models that reject unknown keys. Scalars are strict (no string to
number coercion, no number to bool coercion); integers are accepted where a float is expected.
Geometric and cross-reference checks (robots inside obstacles, polygons, duplicate names ...) live in
:mod:`coopsim.scenario.checks` and run as the last step of validating a :class:`Scenario`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, Strict, model_validator

# ----------------------------------------------------------------------------------------------- types

#: limits (docs/scenario-format.md, "Limits"): coordinates within +-MAX_COORD m, other magnitudes
#: (sizes, durations, rates) up to MAX_MAGNITUDE, at most MAX_ITEMS objects of one kind; with
#: ``allow_inf_nan=False`` on every model no number is inf or NaN
MAX_COORD = 1e5
MAX_MAGNITUDE = 1e6
MAX_ITEMS = 10_000
Float = Annotated[float, Strict(), Field(ge=-MAX_COORD, le=MAX_COORD)]
Int = Annotated[int, Strict()]
Bool = Annotated[bool, Strict()]
Str = Annotated[str, Strict()]
PosFloat = Annotated[float, Strict(), Field(gt=0, le=MAX_MAGNITUDE)]
NonNegFloat = Annotated[float, Strict(), Field(ge=0, le=MAX_MAGNITUDE)]
Prob = Annotated[float, Strict(), Field(ge=0, le=1)]
Unit = Annotated[float, Strict(), Field(ge=0, le=1)]
Angle = Annotated[float, Strict(), Field(ge=-360, le=360)]
Name = Annotated[str, Strict(), Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\- ]*$")]

FeatureSelector = Annotated[str, Strict(), Field(pattern=r"^[a-z][a-z0-9_]*(\.[a-z0-9_]+)*$", max_length=64)]

Vec2 = tuple[Float, Float]
Vec3 = tuple[Float, Float, Float]
Size2 = tuple[PosFloat, PosFloat]
Color = tuple[Unit, Unit, Unit]
Polygon = Annotated[tuple[Vec2, ...], Field(min_length=3, max_length=256)]

Texture = Literal["none", "sand", "concrete", "grass", "gravel", "asphalt"]
TerrainKind = Literal["ground", "water"]

#: default colour of a water patch (river blue) and of its quay walls (concrete)
WATER_COLOR: tuple[float, float, float] = (0.16, 0.36, 0.62)
BANK_COLOR: tuple[float, float, float] = (0.62, 0.60, 0.56)
#: quay-wall settings a water patch gets when its table leaves them out
WATER_BANK_DEFAULTS: dict[str, Any] = {"bank_height": 0.45, "bank_thickness": 0.3, "bank_color": BANK_COLOR}
RobotKind = Literal["atrv_jr", "blimp"]

#: the sensors each robot kind carries, with the per-kind defaults that differ from the model defaults
KIND_SENSORS: dict[str, dict[str, dict[str, Any]]] = {
    "atrv_jr": {
        "laser": {},
        "sonar": {},
        "camera": {},
        "pano_camera": {},
        "gps": {},
        "compass": {},
        "imu": {},
        "odometry": {},
    },
    "blimp": {
        "down_camera": {},
        "camera": {"enabled": False, "tilt_deg": -20.0},
        "gps": {},
        "compass": {},
        "imu": {},
        "barometer": {},
    },
}

#: default start altitude per robot kind (m above the ground)
KIND_START_Z: dict[str, float] = {"atrv_jr": 0.0, "blimp": 10.0}

#: footprint radius (m) used to check that a robot does not start inside an obstacle
KIND_RADIUS: dict[str, float] = {"atrv_jr": 0.45, "blimp": 1.5}


class _Model(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", use_attribute_docstrings=True, allow_inf_nan=False)


# ------------------------------------------------------------------------------------------------ site


class Wind(_Model):
    """Weak wind acting on the blimp: constant mean plus first-order (Ornstein-Uhlenbeck) gusts."""

    mean: Vec2 = (0.0, 0.0)
    """mean wind velocity [vx, vy] (m/s, ENU)"""
    gust_sigma: NonNegFloat = 0.0
    """standard deviation of the gust velocity per axis (m/s)"""
    gust_tau: PosFloat = 5.0
    """gust correlation time (s)"""


class Site(_Model):
    size: Size2
    """site extent [x, y] (m); the site is the rectangle [0, x] × [0, y]"""
    ground_color: Color = (0.45, 0.42, 0.38)
    """colour of the bare ground [r, g, b] (0..1)"""
    ground_friction: Annotated[float, Strict(), Field(gt=0, le=5)] = 0.8
    """lateral friction coefficient of the bare ground (0 < f <= 5)"""
    ground_texture: Texture = "none"
    """surface label of the bare ground: none, sand, concrete, grass, gravel or asphalt; validated and
    kept, but not rendered (cameras see ground_color)"""
    wind: Wind = Wind()
    """wind acting on the blimp ([site.wind])"""
    fence_height: Annotated[float, Strict(), Field(ge=0, le=5)] = 0.0
    """height of a fence around the site (m, 0..5; 0 = no fence). The fence stands just outside the
    site's edges (0.2 m thick), keeps the ground robot on the site (so it cannot drive round a river
    or debris beyond the edge) and is seen by its laser and sonar when at least 0.45 m high; the
    blimp flies over it. Not a GPS sky blocker"""


class Terrain(_Model):
    """A ground patch. Flat (``slope_deg = 0, height = 0``): only colour and friction change.
    Platform (``slope_deg = 0, height > 0``): a raised block of that height.
    Ramp (``slope_deg > 0``): the surface rises from 0 at the polygon's lowest extent along
    ``slope_heading_deg`` at ``slope_deg`` until it reaches ``height``, then stays flat at ``height``.
    Water (``kind = "water"``): a river, canal or pond, flat, drawn in ``color`` (default water blue),
    impassable for the ground robot: a quay wall ``bank_height`` high stands along every edge of the
    polygon, just inside it, so the ATRV-Jr is stopped at the bank and its laser and sonar see the
    bank; the blimp flies over. A bridge is a gap of dry land between two water patches (see
    "Water and bridges" in docs/scenario-format.md)."""

    name: Name
    """unique name among [[terrain]]"""
    polygon: Polygon
    """outline [[x, y], ...] (m): simple (not self-intersecting), 3..256 points, CW or CCW, inside the site"""
    kind: TerrainKind = "ground"
    """ground (a drivable patch, ramp or platform) or water (impassable for ground robots, a quay wall
    on every edge)"""
    color: Color = (0.5, 0.5, 0.5)
    """surface colour [r, g, b] (0..1); a water patch without a colour gets [0.16, 0.36, 0.62]"""
    texture: Texture = "none"
    """surface label: none, sand, concrete, grass, gravel or asphalt; validated and kept, but not rendered
    (cameras see color; set friction for the physics)"""
    friction: Annotated[float, Strict(), Field(gt=0, le=5)] = 0.8
    """lateral friction coefficient of the surface (sand ≈ 0.45, concrete ≈ 0.9)"""
    slope_deg: Annotated[float, Strict(), Field(ge=0, lt=60)] = 0.0
    """ramp inclination (deg, 0 <= s < 60); 0 = flat patch or platform; water is flat"""
    slope_heading_deg: Angle = 0.0
    """direction in which a ramp rises (deg CCW from east)"""
    height: Annotated[float, Strict(), Field(ge=0, le=50)] = 0.0
    """top height of a ramp or platform (m, 0..50); a ramp needs height > 0; water has height 0"""
    bank_height: Annotated[float, Strict(), Field(ge=0.45, le=3)] | None = None
    """water only (default 0.45): height of the quay wall along the patch's edges (m, 0.45..3). The
    ATRV-Jr's sonars are 0.18-0.23 m, its laser 0.39 m and its camera 0.59 m above the ground: a
    0.45 m wall returns the laser and sonar beams, and the camera, 0.14 m above its top, sees the water
    beyond it (from about 4x its distance to the wall on); a higher wall hides the water from the
    ground robot"""
    bank_thickness: Annotated[float, Strict(), Field(ge=0.1, le=2)] | None = None
    """water only (default 0.3): thickness of the quay wall (m, 0.1..2), laid inside the polygon along
    each edge"""
    bank_color: Color | None = None
    """water only (default [0.62, 0.6, 0.56], concrete): colour of the quay wall [r, g, b] (0..1)"""

    @model_validator(mode="before")
    @classmethod
    def _water_defaults(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        if data.get("kind") == "water":
            defaults = {"color": WATER_COLOR, **WATER_BANK_DEFAULTS}
            return {
                **{k: v for k, v in defaults.items() if data.get(k) is None},
                **{k: v for k, v in data.items() if v is not None},
            }
        given = [k for k in WATER_BANK_DEFAULTS if data.get(k) is not None]
        if given:
            raise ValueError("\n".join(f'{k}: only a water patch (kind = "water") has a bank' for k in given))
        return data

    @property
    def is_water(self) -> bool:
        """True for a water patch (``kind = "water"``)."""
        return self.kind == "water"


# ------------------------------------------------------------------------------------------- obstacles


class Building(_Model):
    name: Name
    """unique name among [[buildings]]"""
    center: Vec2
    """footprint centre [x, y] (m), inside the site"""
    size: Size2
    """footprint [w, d] (m): w along the building's local x (at yaw 0: east), d along local y"""
    yaw_deg: Angle = 0.0
    """rotation of the footprint (deg CCW from east)"""
    height: PosFloat = 6.0
    """roof height (m); for a collapsed building the height of the rubble heap"""
    color: Color = (0.7, 0.68, 0.62)
    """wall colour [r, g, b] (0..1)"""
    state: Literal["intact", "collapsed"] = "intact"
    """intact (a box) or collapsed (an irregular heap; blocks the ground robot)"""


class Wall(_Model):
    """A straight wall segment (indoor scenes); the footprint is the segment thickened by ``thickness``."""

    name: Name | None = None
    """optional label, unique among named [[walls]]"""
    start: Vec2
    """one end of the wall's centre line [x, y] (m), inside the site"""
    end: Vec2
    """the other end [x, y] (m), distinct from start"""
    thickness: PosFloat = 0.15
    """wall thickness (m)"""
    height: PosFloat = 2.5
    """wall height (m)"""
    color: Color = (0.85, 0.85, 0.8)
    """colour [r, g, b] (0..1)"""


class Debris(_Model):
    name: Name
    """unique name among [[debris]]"""
    center: Vec2
    """footprint centre [x, y] (m), inside the site"""
    size: Size2
    """footprint [w, d] (m) along the local x and y axes"""
    yaw_deg: Angle = 0.0
    """rotation of the footprint (deg CCW from east)"""
    height: PosFloat = 1.0
    """height of the pile (m)"""
    color: Color = (0.5, 0.45, 0.4)
    """colour [r, g, b] (0..1)"""
    blocks_ground: Bool = True
    """True: a solid obstacle for the ground robot; False: low rubble it can drive over (visual only)"""


class Tree(_Model):
    position: Vec2
    """trunk position [x, y] (m), inside the site"""
    height: PosFloat = 8.0
    """total height (m)"""
    crown_radius: PosFloat = 2.5
    """radius of the crown (m); the crown blocks the GPS sky view nearby (sensors.gps.dropout_near_m)"""
    trunk_radius: PosFloat = 0.2
    """radius of the trunk (m), the part that blocks the ground robot"""


class Car(_Model):
    """A parked car (static box)."""

    position: Vec2
    """centre [x, y] (m), inside the site"""
    yaw_deg: Angle = 0.0
    """heading of the car's length axis (deg CCW from east)"""
    color: Color = (0.6, 0.1, 0.1)
    """body colour [r, g, b] (0..1)"""
    size: Size2 = (4.2, 1.8)
    """footprint [length, width] (m)"""
    height: PosFloat = 1.5
    """height (m)"""


class Mover(_Model):
    """A person or car moving along waypoints at constant speed (a dynamic obstacle, thesis 4.3)."""

    name: Name
    """unique name among [[movers]]"""
    kind: Literal["person", "car"]
    """person or car (sets the body shape and size)"""
    waypoints: Annotated[tuple[Vec2, ...], Field(min_length=2, max_length=256)]
    """path [[x, y], ...] (m), 2..256 points inside the site; the mover starts at the first"""
    speed: Annotated[float, Strict(), Field(gt=0, le=30)] = 1.0
    """constant speed along the path (m/s, 0 < v <= 30)"""
    loop: Bool = True
    """True: after the last waypoint go back to the first; False: walk back and forth"""
    color: Color | None = None
    """body colour [r, g, b] (0..1); default chosen by the world per kind"""


class Victim(_Model):
    name: Name
    """unique name among [[victims]]"""
    position: Vec2
    """true position [x, y] (m), inside the site and not inside a solid obstacle"""
    color: Color = (1.0, 0.3, 0.0)
    """clothing colour [r, g, b] (0..1); distinct from the scenery so cameras can spot it"""
    covered: Bool = False
    """true: inside an open-topped cover (rubble walls ~1.2 m high, ~3 x 2.2 m) that hides the victim
    from ground-level sensors while it stays visible from above (the blimp); false: in the open"""


class Place(_Model):
    """Ground-truth place for evaluation only; no algorithm may read it."""

    name: Name
    """unique name among [[places]] (referenced by mission.goal_place)"""
    polygon: Polygon
    """outline [[x, y], ...] (m): simple, 3..256 points, inside the site"""


class GpsDenied(_Model):
    """A GPS-denied zone: no GPS receiver gets a fix while its antenna is inside the polygon (under a
    dense tree canopy, beside or inside a collapsed building, a jammed area). Outside, the usual
    sky-view drop-outs near tall buildings and trees still apply (``sensors.gps.dropout_near_m``)."""

    name: Name
    """unique name among [[gps_denied]]"""
    polygon: Polygon
    """outline [[x, y], ...] (m): simple, 3..256 points, inside the site"""


# ---------------------------------------------------------------------------------------------- robots


class _Sensor(_Model):
    enabled: Bool = True
    """false switches the sensor off (no observations)"""


class Laser(_Sensor):
    beams: Literal[181, 361] = 181
    """181 (1° steps) or 361 (0.5° steps) over the 180° in front"""
    max_range: Annotated[float, Strict(), Field(gt=0, le=80)] = 30.0
    """maximum range (m, 0 < r <= 80); beams with no return read max_range"""
    sigma: NonNegFloat = 0.015
    """range noise standard deviation (m)"""
    rate_hz: Annotated[float, Strict(), Field(gt=0, le=75)] = 8.0
    """scan rate (Hz)"""


class Sonar(_Sensor):
    max_range: Annotated[float, Strict(), Field(gt=0, le=15)] = 5.0
    """maximum range of each of the 17 transducers (m, 0 < r <= 15)"""
    sigma: NonNegFloat = 0.03
    """range noise standard deviation (m)"""
    specular_prob: Prob = 0.05
    """probability that a reading is lost to a specular reflection (reads max_range), 0..1"""
    crosstalk_prob: Prob = 0.02
    """probability that a reading is a crosstalk echo of a neighbour (reads too short), 0..1"""
    rate_hz: Annotated[float, Strict(), Field(gt=0, le=50)] = 4.0
    """ring update rate (Hz)"""


class Camera(_Sensor):
    width: Annotated[int, Strict(), Field(ge=8, le=1920)] = 160
    """image width (pixels, 8..1920)"""
    height: Annotated[int, Strict(), Field(ge=8, le=1080)] = 120
    """image height (pixels, 8..1080)"""
    fov_deg: Annotated[float, Strict(), Field(gt=1, lt=170)] = 48.8
    """horizontal field of view (deg); the Sony EVI-D31 spans 48.8° (wide) to 4.4° (tele)"""
    pan_deg: Annotated[float, Strict(), Field(ge=-180, le=180)] = 0.0
    """pan relative to the robot's forward axis (deg, positive = left)"""
    tilt_deg: Annotated[float, Strict(), Field(ge=-90, le=90)] = 0.0
    """tilt (deg, positive = up, negative = down)"""
    rate_hz: Annotated[float, Strict(), Field(gt=0, le=30)] = 2.0
    """frame rate (Hz)"""


class DownCamera(_Sensor):
    width: Annotated[int, Strict(), Field(ge=8, le=1920)] = 160
    """image width (pixels, 8..1920)"""
    height: Annotated[int, Strict(), Field(ge=8, le=1080)] = 120
    """image height (pixels, 8..1080)"""
    fov_deg: Annotated[float, Strict(), Field(gt=1, lt=170)] = 60.0
    """horizontal field of view (deg)"""
    rate_hz: Annotated[float, Strict(), Field(gt=0, le=30)] = 1.0
    """frame rate (Hz)"""


class PanoCamera(_Sensor):
    sectors: Annotated[int, Strict(), Field(ge=1, le=36)] = 8
    """views of 360/sectors degrees tiling the circle; one is rendered per frame (1..36)"""
    width: Annotated[int, Strict(), Field(ge=8, le=640)] = 40
    """pixels per sector (8..640)"""
    height: Annotated[int, Strict(), Field(ge=8, le=480)] = 30
    """image height (pixels, 8..480)"""
    tilt_deg: Annotated[float, Strict(), Field(ge=-60, le=60)] = 0.0
    """tilt of every sector's view (deg, positive = up)"""
    rate_hz: Annotated[float, Strict(), Field(gt=0, le=30)] = 4.0
    """sectors rendered per second: the panorama is whole every sectors/rate_hz seconds"""


class Gps(_Sensor):
    enabled: Bool = True
    """false removes the GPS receiver for the whole mission (a GPS-denied robot): the robot's
    observation has no ``gps`` entry and its pose estimate dead-reckons on odometry, compass and gyros;
    for GPS-denied areas see [[gps_denied]]"""
    sigma: NonNegFloat = 2.0
    """position noise per horizontal axis (m)"""
    rate_hz: Annotated[float, Strict(), Field(gt=0, le=20)] = 1.0
    """fix rate (Hz)"""
    dropout_near_m: NonNegFloat = 5.0
    """no fix within this distance of a building or tree crown (sky view blocked)"""


class Compass(_Sensor):
    sigma_deg: NonNegFloat = 3.0
    """heading noise standard deviation (deg)"""
    delay_s: Annotated[float, Strict(), Field(ge=0, le=10)] = 0.5
    """measurement delay (s, 0..10)"""
    rate_hz: Annotated[float, Strict(), Field(gt=0, le=100)] = 8.0
    """output rate (Hz)"""


class Imu(_Sensor):
    sigma_deg: NonNegFloat = 0.5
    """noise of roll/pitch/yaw angles (deg)"""
    gyro_bias_deg_s: NonNegFloat = 0.05
    """rate-gyro bias (deg/s), drawn once per run"""
    rate_hz: Annotated[float, Strict(), Field(gt=0, le=400)] = 8.0
    """output rate (Hz)"""


class Odometry(_Sensor):
    slip: Annotated[float, Strict(), Field(ge=0, lt=1)] = 0.05
    """relative wheel-speed error (fraction, 0 <= slip < 1)"""
    rate_hz: Annotated[float, Strict(), Field(gt=0, le=400)] = 8.0
    """output rate (Hz)"""


class Barometer(_Sensor):
    sigma: NonNegFloat = 0.5
    """altitude noise (m)"""
    rate_hz: Annotated[float, Strict(), Field(gt=0, le=100)] = 4.0
    """output rate (Hz)"""


class Sensors(_Model):
    """Sensor settings. A sensor the robot kind does not carry is None; one it carries is always
    present after validation (filled with the kind's defaults) and may be switched off with
    ``enabled = false``."""

    laser: Laser | None = None
    """SICK LMS-200, 180° in front (ATRV-Jr)"""
    sonar: Sonar | None = None
    """ring of 17 ultrasound sensors: 5 forward, 10 side, 2 rear (ATRV-Jr)"""
    camera: Camera | None = None
    """pan-tilt colour camera facing forward (ATRV-Jr; optional forward camera on the blimp)"""
    down_camera: DownCamera | None = None
    """downward-looking camera (blimp)"""
    pano_camera: PanoCamera | None = None
    """panoramic colour camera on the camera mast (ATRV-Jr): the place-recognition view, a rolling
    panorama of sectors around the robot (docs/env.md)"""
    gps: Gps | None = None
    """GPS receiver (both)"""
    compass: Compass | None = None
    """computerized compass (both)"""
    imu: Imu | None = None
    """DMU / rate gyros: roll, pitch, yaw (both)"""
    odometry: Odometry | None = None
    """wheel odometry (ATRV-Jr)"""
    barometer: Barometer | None = None
    """barometric altitude (blimp)"""


class Start(_Model):
    x: Float
    """start position east (m), inside the site"""
    y: Float
    """start position north (m), inside the site"""
    yaw_deg: Angle = 0.0
    """start heading (deg CCW from east; 90 = facing north)"""
    z: Annotated[float, Strict(), Field(ge=0, le=200)] = 0.0
    """start altitude above the ground (m); default 0 for the ATRV-Jr, 10 for the blimp"""


class Robot(_Model):
    kind: RobotKind
    """atrv_jr (ground) or blimp (aerial)"""
    name: Name | None = None
    """a label only; the env names agents ``<descriptor>_<n>`` (``atrvjr_0``, ``blimp_0``)"""
    start: Start
    """start pose {x, y, yaw_deg, z}"""
    sensors: Sensors = Sensors()
    """sensor settings ([robots.sensors.<name>] tables); every table optional"""

    @model_validator(mode="before")
    @classmethod
    def _kind_defaults(cls, data: Any) -> Any:
        if not isinstance(data, dict) or data.get("kind") not in KIND_SENSORS:
            return data
        kind = data["kind"]
        data = dict(data)
        start = data.get("start")
        if isinstance(start, dict) and "z" not in start:
            data["start"] = {**start, "z": KIND_START_Z[kind]}
        sensors = data.get("sensors", {})
        if not isinstance(sensors, dict):
            return data
        carried = KIND_SENSORS[kind]
        for key, value in sensors.items():
            if key in Sensors.model_fields and key not in carried and value is not None:
                raise ValueError(
                    f"sensors.{key}: a {kind} has no {key} sensor; it carries {', '.join(carried)}"
                )
        merged: dict[str, Any] = {}
        for key, value in sensors.items():
            merged[key] = value
        for key, defaults in carried.items():
            given = sensors.get(key)
            if given is None:
                merged[key] = dict(defaults)
            elif isinstance(given, dict):
                merged[key] = {**defaults, **given}
        data["sensors"] = merged
        return data


# ---------------------------------------------------------------------------------- comms and mission


class Comms(_Model):
    base_station: Vec3
    """position of the base station / mapping server antenna [x, y, z] (m)"""
    range_ground: PosFloat = 60.0
    """link range between ground-level nodes (m)"""
    range_air: PosFloat = 250.0
    """link range when one end is airborne (the blimp) (m)"""
    loss: Prob = 0.02
    """packet loss probability per message (0..1)"""
    latency_s: Annotated[float, Strict(), Field(ge=0, le=10)] = 0.05
    """one-way message latency (s, 0..10)"""
    line_of_sight: Bool = True
    """True: buildings and walls between the two ends cut the link"""


class Mission(_Model):
    time_limit_s: Annotated[float, Strict(), Field(gt=0, le=86400)]
    """simulated mission duration (s, 0 < t <= 86400); required"""
    control_hz: Annotated[float, Strict(), Field(gt=0, le=100)] = 8.0
    """control tick rate = env step rate (Hz; the thesis used 0.125 s)"""
    physics_hz: Annotated[float, Strict(), Field(gt=0, le=2000)] = 240.0
    """physics rate (Hz); an integer multiple of control_hz"""
    start: Literal["cold", "warm"] = "cold"
    """cold: learning phase and a first map; warm: start from mission.map_file"""
    map_file: Str | None = None
    """map to start from when ``start = "warm"``; relative paths are relative to the scenario file"""
    goal: Literal["find_victims", "map", "reach_place"] = "map"
    """find_victims (needs [[victims]]), map, or reach_place (needs goal_place)"""
    goal_place: Name | None = None
    """name of a [[places]] entry (required when goal = "reach_place")"""
    features: tuple[FeatureSelector, ...] | None = None
    """feature groups used for mapping; an entry selects the group of that exact name
    ("laser.free_area") or every group under that prefix ("imu" = imu.roll, imu.pitch, imu.yaw;
    "cam" = every camera group), and naming "gps" makes the documented hybrid map (GPS dims beside
    appearance). None (the default) = appearance only: the learning phase keeps, per robot, the
    candidate groups with a place signal, a fixed length and within range, then the lc = 2 least correlated
    (5.22)-(5.26); GPS is never a state feature then (docs/mission.md)"""
    found_radius_m: PosFloat = 5.0
    """a victim counts as found when reported within this distance of its true position"""
    reach_radius_m: PosFloat = 3.0
    """a victim counts as reached (aid delivered) when a ground robot's true position comes within
    this distance of it (m, > 0)"""
    allocation: Literal["none", "hungarian"] = "none"
    """victim allocation among the ground robots: "hungarian" = the mapping server assigns each
    victim on the shared map to at most one ground robot (Hungarian method on distances, leases
    published with the map; docs/mission.md, "Large teams"); "none" = each ground robot picks its own
    goal (the nearest by its plan)"""


class RewardTerms(_Model):
    """Weights of the PettingZoo env's per-agent reward terms (docs/env.md, "Rewards"); each is >= 0 and
    its sign is fixed by its meaning (penalties are subtracted)."""

    time: NonNegFloat = 0.01
    """penalty per control tick, every live agent"""
    victim_found: NonNegFloat = 10.0
    """bonus to the agent(s) that first see a victim (once per victim and episode, team-wide)"""
    victim_reached: NonNegFloat = 0.0
    """bonus to the ground robot that first comes within mission.reach_radius_m of a victim (once per
    victim and episode)"""
    approach: NonNegFloat = 0.0
    """shaping per metre by which the agent got closer to the nearest victim not yet reached (negative
    when it moves away; potential-based, so it does not change the optimal policy)"""
    coverage: NonNegFloat = 0.0
    """bonus per coverage cell (reward.coverage_cell_m) the agent is the first of the team to enter"""
    collision: NonNegFloat = 1.0
    """penalty per tick in contact with anything but the supporting ground (ATRV-Jr) / anything (blimp)"""
    crash: NonNegFloat = 10.0
    """penalty once, on termination (ATRV-Jr flipped, blimp crashed)"""


class Reward(RewardTerms):
    """The env's reward ([reward]): the terms for every robot kind, and per kind a table of its own
    ([reward.atrv_jr], [reward.blimp]) whose terms replace these for that kind; a term the kind's
    table leaves out takes its built-in default, not the [reward] value."""

    coverage_cell_m: Annotated[float, Strict(), Field(ge=0.5, le=100)] = 2.0
    """side of the square coverage cells (m, 0.5..100)"""
    atrv_jr: RewardTerms | None = None
    """the ATRV-Jr's own terms (per-kind shaping)"""
    blimp: RewardTerms | None = None
    """the blimp's own terms (per-kind shaping)"""

    def terms(self, kind: str) -> RewardTerms:
        """The terms that apply to robot ``kind``."""
        own = getattr(self, kind, None)
        return own if own is not None else self


# ------------------------------------------------------------------------------------------ scenario


class KindSensors(_Model):
    """Sensor tables shared by the robots of one kind (``[kind_sensors.<kind>.<sensor>]``)."""

    atrv_jr: Sensors | None = None
    """tables for every ATRV-Jr ([kind_sensors.atrv_jr.<sensor>])"""
    blimp: Sensors | None = None
    """tables for every blimp ([kind_sensors.blimp.<sensor>])"""


class Scenario(_Model):
    name: Name
    """scenario name (letters, digits, _ . - and spaces; 1..64 characters)"""
    description: Str = ""
    """one line shown by `coopsim scenario list`"""
    seed: Annotated[int, Strict(), Field(ge=0, lt=2**63)] = 0
    """seed of the env when none is given (``parallel_env(sc)``) and of ``coopsim run`` without
    ``--seed``; evaluation seeds always replace it"""
    site: Site
    """the site ([site]); required"""
    terrain: Annotated[tuple[Terrain, ...], Field(max_length=MAX_ITEMS)] = ()
    """ground patches, ramps and platforms ([[terrain]])"""
    buildings: Annotated[tuple[Building, ...], Field(max_length=MAX_ITEMS)] = ()
    """intact and collapsed buildings ([[buildings]])"""
    walls: Annotated[tuple[Wall, ...], Field(max_length=MAX_ITEMS)] = ()
    """wall segments, for indoor scenes ([[walls]])"""
    debris: Annotated[tuple[Debris, ...], Field(max_length=MAX_ITEMS)] = ()
    """rubble piles and furniture-like boxes ([[debris]])"""
    trees: Annotated[tuple[Tree, ...], Field(max_length=MAX_ITEMS)] = ()
    """trees ([[trees]])"""
    cars: Annotated[tuple[Car, ...], Field(max_length=MAX_ITEMS)] = ()
    """parked cars ([[cars]])"""
    movers: Annotated[tuple[Mover, ...], Field(max_length=MAX_ITEMS)] = ()
    """moving people and cars ([[movers]])"""
    victims: Annotated[tuple[Victim, ...], Field(max_length=MAX_ITEMS)] = ()
    """victims to find ([[victims]])"""
    places: Annotated[tuple[Place, ...], Field(max_length=MAX_ITEMS)] = ()
    """ground-truth places, for evaluation only ([[places]])"""
    gps_denied: Annotated[tuple[GpsDenied, ...], Field(max_length=MAX_ITEMS)] = ()
    """GPS-denied zones ([[gps_denied]]): no GPS fix inside them"""
    # min 1 is checked in checks.py (a length error here would repeat every bad robot's error)
    kind_sensors: KindSensors = KindSensors()
    """sensor settings shared by every robot of a kind ([kind_sensors.<kind>.<sensor>] tables, e.g.
    the camera rates of a big team: ``[kind_sensors.blimp.down_camera] rate_hz = 0.5``); a robot's own
    [robots.sensors.<sensor>] values win, the kind's built-in defaults come last"""
    robots: Annotated[tuple[Robot, ...], Field(max_length=64, json_schema_extra={"minItems": 1})]
    """the team ([[robots]]), 1..64 robots; required"""
    comms: Comms | None = None
    """communication model ([comms]); absent = perfect communication"""
    mission: Mission
    """the mission ([mission]); required"""
    reward: Reward = Reward()
    """the PettingZoo env's reward ([reward]); absent = the defaults"""

    _source: Path | None = PrivateAttr(default=None)

    @model_validator(mode="before")
    @classmethod
    def _merge_kind_sensors(cls, data: Any) -> Any:
        """Each robot's sensor tables = the kind's [kind_sensors] tables updated by its own."""
        if not isinstance(data, dict) or not isinstance(data.get("kind_sensors"), dict):
            return data
        shared = data["kind_sensors"]
        for kind, tables in shared.items():
            if kind in KIND_SENSORS and isinstance(tables, dict):
                for key, value in tables.items():
                    if key in Sensors.model_fields and key not in KIND_SENSORS[kind] and value is not None:
                        raise ValueError(
                            f"kind_sensors.{kind}.{key}: a {kind} has no {key} sensor; it carries "
                            f"{', '.join(KIND_SENSORS[kind])}"
                        )
        robots = data.get("robots")
        if not isinstance(robots, (list, tuple)):
            return data
        out = []
        for r in robots:
            tables = shared.get(r.get("kind")) if isinstance(r, dict) else None
            if not isinstance(tables, dict) or not isinstance(r.get("sensors", {}), dict):
                out.append(r)
                continue
            own = r.get("sensors", {})
            merged = dict(own)
            for key, value in tables.items():
                if not isinstance(value, dict):
                    continue
                mine = own.get(key)
                if mine is None and key not in own:
                    merged[key] = dict(value)
                elif isinstance(mine, dict):
                    merged[key] = {**value, **mine}
            out.append({**r, "sensors": merged})
        return {**data, "robots": out}

    @model_validator(mode="after")
    def _semantic_checks(self) -> Scenario:
        from coopsim.scenario.checks import check_scenario

        problems = check_scenario(self)
        if problems:
            raise ValueError("\n".join(problems))  # one problem per line (see io._describe)
        return self

    # the source path is bookkeeping, not content: equality and hashing ignore it
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Scenario):
            return NotImplemented
        return self.__dict__ == other.__dict__

    def __hash__(self) -> int:
        return hash(tuple(self.__dict__.values()))

    @property
    def source(self) -> Path | None:
        """The file this scenario was loaded from (None if built in code)."""
        return self._source

    @property
    def map_path(self) -> Path | None:
        """``mission.map_file`` resolved relative to the scenario file (None if not set)."""
        if self.mission.map_file is None:
            return None
        p = Path(self.mission.map_file).expanduser()
        if not p.is_absolute() and self._source is not None:
            p = self._source.parent / p
        return p

    def robots_of_kind(self, kind: str) -> tuple[Robot, ...]:
        return tuple(r for r in self.robots if r.kind == kind)
