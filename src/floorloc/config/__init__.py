"""The floor description: TOML -> a validated, frozen config.  The only module that knows the file format.

Every problem is reported at once, each as ``key.path: what is wrong (got value)``.
Units are SI throughout: m, N, Pa, kg.

pydantic does all the checking, so every problem carries pydantic's own location: a sensor is one member
of a union tagged by its ``kind``, and the checks that involve several keys are model validators that
name the key each problem is about.  The wording lives in ``config.messages``, the checks across keys in
``config.checks``, a floor of many panels in ``config.tiled``.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import tomllib
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictInt, ValidationError, field_validator, model_validator
from pydantic_core import InitErrorDetails, PydanticCustomError

from floorloc.config.messages import choices, fmt, problem_line
from floorloc.errors import ConfigError, quote
from floorloc.io.files import check_input_file, read_text
from floorloc.robot import wheel_loads

EdgeKind = Literal["free", "simply_supported", "clamped"]
EDGE_NAMES = ("left", "right", "bottom", "top")
EDGE_KINDS = ("free", "simply_supported", "clamped")
STRESS_COMPONENTS = ("xx", "yy", "xy")
#: Longest side of a plate [m]: a kilometre is beyond any hall (a plate of 1e300 m would put every sensor at
#: one point of its mesh's tolerance).
MAX_PLATE_SIDE = 1e3
#: Panel corners (pedestals) one tiled floor may have: a 20 m x 20 m hall has 1,225; 10^6 is ~360 m square.
MAX_PEDESTALS = 1_000_000


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


Point = tuple[float, float]


class Edges(_Frozen):
    """Boundary condition of each plate edge: left (x = 0), right (x = Lx), bottom (y = 0), top (y = Ly)."""

    left: EdgeKind
    right: EdgeKind
    bottom: EdgeKind
    top: EdgeKind


class Plate(_Frozen):
    size: tuple[float, float] = Field(description="Lx, Ly [m]; the plate spans [0, Lx] x [0, Ly]")
    thickness: float = Field(gt=0, description="[m]")
    youngs_modulus: float = Field(gt=0, description="[Pa]")
    poisson_ratio: float = Field(ge=0, lt=0.5)
    element_size: float = Field(gt=0, description="largest element edge [m]")
    edges: Edges
    density: float | None = Field(
        default=None, gt=0, description="[kg/m^3]; the plate's self-weight holds the load cells down (tared out)"
    )
    max_deflection: float | None = Field(default=None, gt=0, description="[m]; the robot may bend the plate this far")

    @field_validator("size")
    @classmethod
    def _positive_size(cls, v):
        if min(v) <= 0:
            raise ValueError(f"both sides must be > 0 (got {fmt(list(v))})")
        if max(v) > MAX_PLATE_SIDE:
            raise ValueError(f"each side must be at most {MAX_PLATE_SIDE:g} m, a kilometre (got {fmt(list(v))})")
        return v

    @field_validator("edges", mode="before")
    @classmethod
    def _one_kind_for_all(cls, v):
        if isinstance(v, str):
            if v not in EDGE_KINDS:
                raise ValueError(f"must be one of {choices(EDGE_KINDS)} or a table per edge (got {quote(v)})")
            return dict.fromkeys(EDGE_NAMES, v)
        return v


class Support(_Frozen):
    """A point that carries load and measures nothing (a pedestal, a foot)."""

    position: Point
    stiffness: float | Literal["rigid"] = Field(description='"rigid" or [N/m]')

    @field_validator("stiffness", mode="before")
    @classmethod
    def _rigid_or_positive(cls, v):
        return _rigid_or_positive(v)


class _SensorBase(_Frozen):
    id: str = Field(min_length=1)
    position: Point
    noise_std: float = Field(gt=0, description="[N] for load cells, [Pa] for stress sensors")


class LoadCell(_SensorBase):
    """A load cell under the plate: a spring [N/m] that reads the force it carries [N]."""

    kind: Literal["load_cell"]
    stiffness: float = Field(gt=0, description="[N/m]")
    capacity: float | None = Field(default=None, gt=0, description="rated load [N]")
    unit: ClassVar[str] = "N"


class StressSensor(_SensorBase):
    """A gauge on the top surface that reads one stress component [Pa]."""

    kind: Literal["stress"]
    component: Literal["xx", "yy", "xy"] = Field(description="which top-surface stress")
    unit: ClassVar[str] = "Pa"


#: One ``[[sensors]]`` table: its ``kind`` picks the model (and so the keys it takes).
Sensor = Annotated[LoadCell | StressSensor, Field(discriminator="kind")]


#: The most a robot may weigh, payload included [kg]: 100 t (a forklift with its load is ~10 t).
MAX_ROBOT_MASS = 1e5


class Robot(_Frozen):
    mass: float = Field(gt=0, le=MAX_ROBOT_MASS, description="[kg]; at most 100 t (a forklift with its load is ~10 t)")
    wheels: tuple[Point, ...] = Field(description="contact points in the body frame, x forward [m]; 3 or more")
    center_of_mass: Point = Field(description="in the body frame [m]")

    @field_validator("wheels")
    @classmethod
    def _three_not_on_a_line(cls, v):
        if len(v) < 3:
            raise ValueError(f"needs at least 3 items (got {len(v)})")
        wheels = np.array(v)
        a = np.vstack([np.ones(len(wheels)), wheels.T])
        if np.linalg.matrix_rank(a, tol=1e-9 * max(1.0, np.abs(wheels).max())) < 3:
            raise ValueError("all wheels on one line, the robot would tip over")
        return v

    @model_validator(mode="after")
    def _center_of_mass_inside_the_wheels(self):
        loads = wheel_loads(self.mass, np.array(self.wheels), np.array(self.center_of_mass))
        bad = np.flatnonzero(loads <= 0)
        if bad.size:
            i = int(bad[0])
            _raise_problems(
                "Robot",
                [
                    (
                        ("center_of_mass",),
                        f"outside the wheels' support polygon, robot.wheels[{i}] would carry {loads[i]:.3g} N "
                        f"(got {fmt(list(self.center_of_mass))})",
                    )
                ],
            )
        return self


class FleetRobot(Robot):
    """One of several robots (``[[robots]]``): a ``[robot]`` table with an id and, if it carries something
    unknown, the range of that payload (extra mass at the centre of mass, which may change at any time)."""

    id: str = Field(min_length=1, description="unique; names the robot's files (letters, digits, '_', '-', '.')")
    payload: tuple[float, float] | None = Field(default=None, description="[min, max] extra mass [kg]")

    @field_validator("id")
    @classmethod
    def _file_name(cls, v):
        if not ROBOT_ID.fullmatch(v):
            raise ValueError(f"must be letters, digits, '_', '-' or '.', not first a '.' (names files; got {quote(v)})")
        return v

    @field_validator("payload")
    @classmethod
    def _range(cls, v):
        if v is not None:
            lo, hi = v
            if lo < 0 or hi < 0:
                raise ValueError(f"both ends must be >= 0 kg (got {fmt(list(v))})")
            if lo > hi:
                raise ValueError(f"min {fmt(lo)} kg is above max {fmt(hi)} kg (got {fmt(list(v))})")
        return v

    @model_validator(mode="after")
    def _loaded_mass(self):
        if self.payload is not None and self.mass + self.payload[1] > MAX_ROBOT_MASS:
            _raise_problems(
                "FleetRobot",
                [
                    (
                        ("payload",),
                        f"robot {quote(self.id)}: mass {fmt(self.mass)} kg plus max {fmt(self.payload[1])} kg is "
                        f"more than a robot may weigh ({fmt(MAX_ROBOT_MASS)} kg, 100 t)",
                    )
                ],
            )
        return self


#: A robot id as it may appear in a file name (groundtruth_<id>.tum).
ROBOT_ID = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]*")


#: Defaults of the optional [motion] keys for the small, slow robots of the paper (0.1 m/s cruise): the
#: no-controls filter's white acceleration [m/s^2, rad/s^2] and the robot's limits [m/s, rad/s].
ACCEL_NOISE, YAW_ACCEL_NOISE = 0.5, 4.0
MAX_SPEED, MAX_YAW_RATE = 0.5, 2.0


class Motion(_Frozen):
    """How the robot moves: how its true motion departs from its commands (paper eqs 18-20), how fast its
    velocities change when the filter knows no commands (v_k = v_{k-1} + a dt, a ~ N(0, accel_noise^2)), and
    its limits, which bound the no-controls filter's velocities and the simulator's commands."""

    velocity_noise: float = Field(gt=0, description="std of eta_x and eta_y [m/s]")
    yaw_rate_noise: float = Field(gt=0, description="std of eta_theta [rad/s]")
    accel_noise: float = Field(default=ACCEL_NOISE, gt=0, description="no-controls: std of the acceleration [m/s^2]")
    yaw_accel_noise: float = Field(
        default=YAW_ACCEL_NOISE, gt=0, description="no-controls: std of the angular acceleration [rad/s^2]"
    )
    max_speed: float = Field(default=MAX_SPEED, gt=0, description="the robot's top speed [m/s]")
    max_yaw_rate: float = Field(default=MAX_YAW_RATE, gt=0, description="the robot's top yaw rate [rad/s]")


class Filter(_Frozen):
    """Particle filter settings; every one can be overridden on the command line."""

    particles: int = Field(default=10_000, ge=2)
    resampling: Literal["systematic", "stratified", "residual", "multinomial"] = "systematic"
    resample_threshold: float = Field(default=0.5, gt=0, le=1, description="resample when ESS < this * N")
    recovery: bool = True
    latency: float = Field(default=0.0, ge=0, description="how long the readings lag their timestamps [s]")
    drift: bool = Field(default=False, description="each channel's zero drift as a state (hour-long runs)")


class Pedestals(_Frozen):
    """A pedestal under every panel corner of a tiled floor: ids from ``id`` with {i}, {j} the corner's grid
    indices (corner (i, j) at (i Lx, j Ly), 0 <= i <= nx, 0 <= j <= ny)."""

    kind: Literal["load_cell", "rigid", "elastic"]
    stiffness: float | None = Field(default=None, gt=0, description="[N/m]; load_cell and elastic")
    noise_std: float | None = Field(default=None, gt=0, description="[N]; load_cell only")
    id: str = Field(default="p{i}_{j}", min_length=1, description="load cell ids, {i} and {j} the grid indices")

    @field_validator("id")
    @classmethod
    def _grid_indices(cls, v):
        try:
            v.format(i=0, j=0)
            ok = "{i}" in v and "{j}" in v
        except (KeyError, IndexError, ValueError):
            ok = False
        if not ok:
            raise ValueError(f"must hold {{i}} and {{j}}, the grid indices, and no other {{}} (got {quote(v)})")
        return v

    @model_validator(mode="after")
    def _keys_of_kind(self):
        need = {"load_cell": ("stiffness", "noise_std"), "elastic": ("stiffness",), "rigid": ()}[self.kind]
        for key in ("stiffness", "noise_std"):
            if key in need and getattr(self, key) is None:
                raise ValueError(f"{key} is required for kind {quote(self.kind)}")
            if key not in need and getattr(self, key) is not None:
                raise ValueError(f"{key} is not used by kind {quote(self.kind)}")
        return self


class TiledFloor(_Frozen):
    """A floor of nx x ny identical panels ([plate] is one panel), joined only through shared pedestals."""

    panels: tuple[StrictInt, StrictInt] = Field(
        description="count along x and y; panel (i, j) spans [i Lx, (i+1) Lx] x ..."
    )
    pedestals: Pedestals | None = None

    @field_validator("panels")
    @classmethod
    def _at_least_one(cls, v):
        if min(v) < 1:
            raise ValueError(f"both counts must be >= 1 (got {fmt(list(v))})")
        if (v[0] + 1) * (v[1] + 1) > MAX_PEDESTALS:
            raise ValueError(f"at most {MAX_PEDESTALS:,} panel corners in one floor (got {fmt(list(v))})")
        return v


class FloorConfig(_Frozen):
    """A floor: the plate, what holds it, what measures it, and the robot that drives on it."""

    name: str | None = None
    plate: Plate
    supports: tuple[Support, ...] = ()
    sensors: tuple[Sensor, ...]
    robot: Robot | None = None
    robots: tuple[FleetRobot, ...] | None = None
    motion: Motion | None = None
    filter: Filter = Filter()
    floor: TiledFloor | None = None

    @model_validator(mode="before")
    @classmethod
    def _pedestal_grid(cls, data):
        """``[floor.pedestals]`` becomes one sensor or support per panel corner (explicit entries win)."""
        return expand_pedestals(data)

    @property
    def extent(self) -> tuple[float, float]:
        """The floor's size [m]: the plate's, or nx Lx by ny Ly of a tiled floor."""
        lx, ly = self.plate.size
        return (lx, ly) if self.floor is None else (self.floor.panels[0] * lx, self.floor.panels[1] * ly)

    @field_validator("sensors")
    @classmethod
    def _at_least_one(cls, v):
        if not v:
            raise ValueError("needs at least 1 item (got 0)")
        return v

    @model_validator(mode="after")
    def _consistent(self):
        _raise_problems("FloorConfig", cross_key_problems(self) + robots_problems(self))
        return self

    @property
    def sensor_ids(self) -> list[str]:
        return [s.id for s in self.sensors]

    @property
    def mesh_points(self) -> np.ndarray:
        """(K, 2) [m]: every support's and sensor's position, each a node of the plate's mesh."""
        return np.array([s.position for s in self.supports] + [s.position for s in self.sensors]).reshape(-1, 2)

    def model_key(self) -> str:
        """sha256 of everything the plate model depends on (not noise, not the robot)."""
        # Every sensor described with both stiffness and component, as when one model held both kinds:
        # the influence fields cached under the earlier keys stay valid.
        both = {"stiffness": None, "component": None}
        desc = {
            "plate": self.plate.model_dump(mode="json", exclude={"density", "max_deflection"}),  # no field changes
            "supports": [s.model_dump(mode="json") for s in self.supports],
            "sensors": [both | s.model_dump(mode="json", exclude={"noise_std", "capacity"}) for s in self.sensors],
        }
        return hashlib.sha256(json.dumps(desc, sort_keys=True).encode()).hexdigest()


# ----------------------------------------------------------------------------- loading


def read_toml(path: str | Path) -> dict:
    """A TOML file as a dict; ConfigError (one line naming the file) if it is missing, unreadable or not TOML."""
    path = Path(path)
    text = read_text(path, _file_error, "a TOML file")  # a device or binary content refused at once; a BOM dropped
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError([f"invalid TOML: {exc}"], source=str(path)) from None


def check_config_file(path: str | Path) -> None:
    """ConfigError (one line naming the file) when ``path`` is not a file a TOML file can be read from (it does
    not exist, is a directory or a device); nothing is read.  A command line checks this first."""
    check_input_file(path, _file_error, "a TOML file")


def _file_error(message: str) -> ConfigError:
    """A config file that cannot be read (``message`` names it): one ConfigError line."""
    return ConfigError([message])


def load_config(path: str | Path) -> FloorConfig:
    """Read and validate a floor TOML file.  Raises ConfigError naming the file and each problem."""
    return parse_config(read_toml(path), source=str(path))


def parse_config(data: dict[str, Any], source: str | None = None) -> FloorConfig:
    """Validate a floor description already parsed into Python objects."""
    try:
        return FloorConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(validation_problems(exc, data), source=source) from None


def validation_problems(exc: ValidationError, data) -> list[str]:
    """A pydantic ValidationError of ``data`` as one ``key.path: what is wrong (got value)`` line per problem.

    The one translation of pydantic's errors: the floor config and the camera's reference file use it.
    """
    errors = exc.errors(include_url=False)
    # A missing or empty sensor list is the consequence of a bad [floor] section whose pedestals would have
    # made the sensors, not a problem of its own.
    floor_bad = any(e["loc"][:1] == ("floor",) for e in errors)
    return [
        problem_line(err, data)
        for err in errors
        if not (floor_bad and err["type"] in ("too_short", "missing") and tuple(err["loc"]) == ("sensors",))
    ]


def _raise_problems(model: str, problems: list[tuple[tuple, str]]) -> None:
    """Raise one pydantic error per (location within the model, message), if any.

    A ValidationError raised in a model validator keeps its errors and their locations (pydantic puts the
    model's own location in front), so these read like every other problem, several at once.
    """
    if problems:
        raise ValidationError.from_exception_data(
            model,
            [
                InitErrorDetails(type=PydanticCustomError("floor", "{problem}", {"problem": m}), loc=loc, input=None)
                for loc, m in problems
            ],
        )


def _rigid_or_positive(v):
    if isinstance(v, str):
        if v != "rigid":
            raise ValueError(f'must be "rigid" or a stiffness in N/m (got {quote(v)})')
        return v
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f'must be "rigid" or a stiffness in N/m (got {fmt(v)})')
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"must be > 0 (got {fmt(v)})")
    return float(v)


# The checks and the tiled floor read this module's models and names, so they are imported last.
from floorloc.config.checks import cross_key_problems, mechanism_reason  # noqa: E402, F401
from floorloc.config.robots import robots_problems  # noqa: E402
from floorloc.config.tiled import expand_pedestals, tiled_problems  # noqa: E402, F401
