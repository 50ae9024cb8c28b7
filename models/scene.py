"""The one scene description every layer is derived from.

A :class:`Scene` is plain, frozen data: the arena, walls, circular and box
obstacles, goals and exits, threats and their motion, buildings, roads, refuges,
hydrants and agent start poses. From it we derive

- the physical layer (:func:`mjrescue.models.builder.build_scene`, an ``MjModel``),
- the discrete layers (:func:`mjrescue.models.evacuation.grid.rasterize` for the evacuation
  grid, the city graph of :mod:`mjrescue.models.rescue.city`).

Coordinates are metres in the arena frame: the lower-left corner is ``(0, 0)``,
``x`` grows to the right (east) and ``y`` upwards (north). Every element has a
``name``; names become MJCF names, so they must be unique within a scene and use
only letters, digits, ``_`` and ``-``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, fields, replace
from typing import Literal

_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_\-]*$")

Material = Literal["wood", "steel", "concrete"]
MATERIALS: tuple[str, ...] = ("wood", "steel", "concrete")


def _check_name(kind: str, name: str) -> None:
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise ValueError(
            f"{kind}.name={name!r} is not a valid element name "
            "(letters, digits, '_' and '-', starting with a letter)"
        )


def _check_positive(kind: str, **values: float) -> None:
    for key, value in values.items():
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{kind}.{key} must be a finite number > 0, got {value!r}")


def _check_finite(kind: str, **values: float) -> None:
    for key, value in values.items():
        if not (isinstance(value, (int, float)) and math.isfinite(value)):
            raise ValueError(f"{kind}.{key} must be a finite number, got {value!r}")


@dataclass(frozen=True)
class Arena:
    """The rectangular floor ``[0, width] x [0, height]``."""

    width: float = 10.0
    """Extent along x, metres."""
    height: float = 10.0
    """Extent along y, metres."""
    border_walls: bool = True
    """Close the arena with four named walls ``wall_south``/``_north``/``_west``/``_east``."""
    wall_thickness: float = 0.1
    """Thickness of the border walls, metres (they lie outside the floor)."""
    wall_height: float = 0.5
    """Height of walls, metres (visual; the physics is planar)."""

    def __post_init__(self) -> None:
        _check_positive("Arena", width=self.width, height=self.height)
        _check_positive("Arena", wall_thickness=self.wall_thickness, wall_height=self.wall_height)

    @property
    def center(self) -> tuple[float, float]:
        return (self.width / 2.0, self.height / 2.0)

    @property
    def area(self) -> float:
        return self.width * self.height


@dataclass(frozen=True)
class Wall:
    """A straight wall segment from ``(x0, y0)`` to ``(x1, y1)``."""

    name: str
    x0: float
    y0: float
    x1: float
    y1: float
    thickness: float = 0.1
    height: float = 0.5

    def __post_init__(self) -> None:
        _check_name("Wall", self.name)
        _check_finite("Wall", x0=self.x0, y0=self.y0, x1=self.x1, y1=self.y1)
        _check_positive("Wall", thickness=self.thickness, height=self.height)
        if self.length <= 0:
            raise ValueError(f"Wall {self.name!r} has zero length")

    @property
    def length(self) -> float:
        return math.hypot(self.x1 - self.x0, self.y1 - self.y0)


@dataclass(frozen=True)
class CircleObstacle:
    """A vertical cylinder of radius ``radius`` centred at ``(x, y)``.

    Circles are mocap bodies in the physical layer, so their positions can change
    per episode without recompiling the model.
    """

    name: str
    x: float
    y: float
    radius: float
    height: float = 0.5

    def __post_init__(self) -> None:
        _check_name("CircleObstacle", self.name)
        _check_finite("CircleObstacle", x=self.x, y=self.y)
        _check_positive("CircleObstacle", radius=self.radius, height=self.height)


@dataclass(frozen=True)
class BoxObstacle:
    """An axis-aligned (or ``yaw``-rotated) box with half extents ``half_x, half_y``."""

    name: str
    x: float
    y: float
    half_x: float
    half_y: float
    yaw: float = 0.0
    """Rotation about z, radians."""
    height: float = 0.5

    def __post_init__(self) -> None:
        _check_name("BoxObstacle", self.name)
        _check_finite("BoxObstacle", x=self.x, y=self.y, yaw=self.yaw)
        _check_positive("BoxObstacle", half_x=self.half_x, half_y=self.half_y, height=self.height)


@dataclass(frozen=True)
class Goal:
    """A target disc (formation goal) of radius ``radius``; not a collider."""

    name: str
    x: float
    y: float
    radius: float = 0.1

    def __post_init__(self) -> None:
        _check_name("Goal", self.name)
        _check_finite("Goal", x=self.x, y=self.y)
        _check_positive("Goal", radius=self.radius)


@dataclass(frozen=True)
class Exit:
    """An exit area (rectangle) agents leave through; not a collider."""

    name: str
    x: float
    y: float
    half_x: float = 0.5
    half_y: float = 0.5

    def __post_init__(self) -> None:
        _check_name("Exit", self.name)
        _check_finite("Exit", x=self.x, y=self.y)
        _check_positive("Exit", half_x=self.half_x, half_y=self.half_y)


@dataclass(frozen=True)
class ThreatMotion:
    """How a threat moves.

    - ``static``: it stays at its start;
    - ``path``: it follows the closed polyline ``waypoints`` at ``speed`` m/s
      (grid layers: one cell per step);
    - ``random``: each step it moves ``speed`` in a direction drawn from the
      env's generator (grid layers: one of the 8 neighbouring cells).
    """

    kind: Literal["static", "path", "random"] = "static"
    waypoints: tuple[tuple[float, float], ...] = ()
    speed: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in ("static", "path", "random"):
            raise ValueError(
                f"ThreatMotion.kind must be 'static', 'path' or 'random', got {self.kind!r}"
            )
        if self.kind == "path" and len(self.waypoints) < 2:
            raise ValueError("ThreatMotion.waypoints needs at least 2 points for kind='path'")
        _check_positive("ThreatMotion", speed=self.speed)


@dataclass(frozen=True)
class Threat:
    """A dangerous rectangle (fire, hazard) centred at ``(x, y)``.

    ``danger_margin`` widens it into the danger area (the evacuation study's
    one-cell ring). Threats are mocap bodies in the physical layer.
    """

    name: str
    x: float
    y: float
    half_x: float = 1.0
    half_y: float = 1.5
    danger_margin: float = 1.0
    motion: ThreatMotion = field(default_factory=ThreatMotion)
    collides: bool = True
    """Whether robots of the physical layer bump into the threat's core."""

    def __post_init__(self) -> None:
        _check_name("Threat", self.name)
        _check_finite("Threat", x=self.x, y=self.y)
        _check_positive("Threat", half_x=self.half_x, half_y=self.half_y)
        if not (math.isfinite(self.danger_margin) and self.danger_margin >= 0):
            raise ValueError(f"Threat.danger_margin must be >= 0, got {self.danger_margin!r}")


def _check_footprint(kind: str, name: str, footprint) -> None:
    if not footprint:
        return
    if len(footprint) < 3 or any(len(p) != 2 for p in footprint):
        raise ValueError(f"{kind} {name!r}: footprint needs at least 3 (x, y) points, got "
                         f"{footprint!r}")
    for p in footprint:
        _check_finite(kind, x=p[0], y=p[1])
    if polygon_area(footprint) <= 0:
        raise ValueError(f"{kind} {name!r}: footprint encloses no area")


def polygon_area(points) -> float:
    """Shoelace area of a closed ring of ``(x, y)`` points (either orientation)."""
    n = len(points)
    s = 0.0
    for k in range(n):
        x0, y0 = points[k]
        x1, y1 = points[(k + 1) % n]
        s += x0 * y1 - x1 * y0
    return abs(s) / 2.0


@dataclass(frozen=True)
class Building:
    """A building with a rectangular footprint (RoboCup Rescue style), or with a
    polygon ``footprint`` (a RoboCup Rescue GML map's building).

    The physical layer shows it as a box ``floors * floor_height`` tall, or a polygon
    prism of that height (a mesh) when it has a ``footprint``; then ``x, y`` is its
    centre and ``half_x, half_y`` the half extents of its bounding box.
    """

    name: str
    x: float
    y: float
    half_x: float
    half_y: float
    floors: int = 1
    material: str = "wood"
    yaw: float = 0.0
    floor_height: float = 3.0
    kind: Literal["building", "refuge", "fire_station"] = "building"
    footprint: tuple[tuple[float, float], ...] = ()
    """Corners of a polygon ground plan in the arena frame, metres (empty: the box)."""

    def __post_init__(self) -> None:
        _check_name("Building", self.name)
        _check_footprint("Building", self.name, self.footprint)
        _check_finite("Building", x=self.x, y=self.y, yaw=self.yaw)
        _check_positive("Building", half_x=self.half_x, half_y=self.half_y)
        _check_positive("Building", floor_height=self.floor_height)
        if not isinstance(self.floors, int) or self.floors < 1:
            raise ValueError(f"Building.floors must be an integer >= 1, got {self.floors!r}")
        if self.material not in MATERIALS:
            raise ValueError(f"Building.material must be one of {MATERIALS}, got {self.material!r}")
        if self.kind not in ("building", "refuge", "fire_station"):
            raise ValueError(f"Building.kind invalid: {self.kind!r}")

    @property
    def ground_area(self) -> float:
        if self.footprint:
            return polygon_area(self.footprint)
        return 4.0 * self.half_x * self.half_y

    @property
    def height(self) -> float:
        return self.floors * self.floor_height


@dataclass(frozen=True)
class Road:
    """A straight road segment between two nodes (the generated city graph's edges),
    or a road area with a polygon ``footprint`` (a RoboCup Rescue GML map's road; its
    segment is then its centre, ``x0 == x1``, ``y0 == y1``)."""

    name: str
    x0: float
    y0: float
    x1: float
    y1: float
    width: float = 6.0
    footprint: tuple[tuple[float, float], ...] = ()
    """Corners of the road's area in the arena frame, metres (empty: the segment)."""

    def __post_init__(self) -> None:
        _check_name("Road", self.name)
        _check_footprint("Road", self.name, self.footprint)
        _check_finite("Road", x0=self.x0, y0=self.y0, x1=self.x1, y1=self.y1)
        _check_positive("Road", width=self.width)

    @property
    def length(self) -> float:
        return math.hypot(self.x1 - self.x0, self.y1 - self.y0)


@dataclass(frozen=True)
class Refuge:
    """A place where brigades refill and rescued civilians go."""

    name: str
    x: float
    y: float
    beds: int = 50

    def __post_init__(self) -> None:
        _check_name("Refuge", self.name)
        _check_finite("Refuge", x=self.x, y=self.y)


@dataclass(frozen=True)
class Hydrant:
    """A water point on a road."""

    name: str
    x: float
    y: float

    def __post_init__(self) -> None:
        _check_name("Hydrant", self.name)
        _check_finite("Hydrant", x=self.x, y=self.y)


@dataclass(frozen=True)
class AgentStart:
    """A robot's start pose."""

    name: str
    x: float
    y: float
    yaw: float = 0.0

    def __post_init__(self) -> None:
        _check_name("AgentStart", self.name)
        _check_finite("AgentStart", x=self.x, y=self.y, yaw=self.yaw)


@dataclass(frozen=True)
class Scene:
    """Everything one task's world holds. Immutable; use :meth:`replace` to vary."""

    name: str
    arena: Arena = field(default_factory=Arena)
    walls: tuple[Wall, ...] = ()
    circles: tuple[CircleObstacle, ...] = ()
    boxes: tuple[BoxObstacle, ...] = ()
    goals: tuple[Goal, ...] = ()
    exits: tuple[Exit, ...] = ()
    threats: tuple[Threat, ...] = ()
    buildings: tuple[Building, ...] = ()
    roads: tuple[Road, ...] = ()
    refuges: tuple[Refuge, ...] = ()
    hydrants: tuple[Hydrant, ...] = ()
    agents: tuple[AgentStart, ...] = ()

    def __post_init__(self) -> None:
        _check_name("Scene", self.name)
        seen: dict[str, str] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("name", "arena"):
                continue
            if not isinstance(value, tuple):
                raise ValueError(f"Scene.{f.name} must be a tuple, got {type(value).__name__}")
            for element in value:
                if element.name in seen:
                    raise ValueError(
                        f"Scene {self.name!r}: element name {element.name!r} is used by "
                        f"both {seen[element.name]} and {f.name}"
                    )
                seen[element.name] = f.name
        for a in self.agents:
            for c in self.circles:
                if math.hypot(a.x - c.x, a.y - c.y) < c.radius:
                    raise ValueError(
                        f"Scene {self.name!r}: agents start {a.name!r} at ({a.x}, {a.y}) lies "
                        f"inside obstacle {c.name!r}"
                    )
            for b in self.boxes:
                dx, dy = a.x - b.x, a.y - b.y
                cy, sy = math.cos(-b.yaw), math.sin(-b.yaw)
                lx, ly = cy * dx - sy * dy, sy * dx + cy * dy
                if abs(lx) < b.half_x and abs(ly) < b.half_y:
                    raise ValueError(
                        f"Scene {self.name!r}: agents start {a.name!r} at ({a.x}, {a.y}) lies "
                        f"inside obstacle {b.name!r}"
                    )

    def replace(self, **changes) -> Scene:
        """A copy with some fields changed (``dataclasses.replace``)."""
        return replace(self, **changes)

    @property
    def element_names(self) -> tuple[str, ...]:
        out: list[str] = []
        for f in fields(self):
            if f.name in ("name", "arena"):
                continue
            out.extend(e.name for e in getattr(self, f.name))
        return tuple(out)
