"""Readers for RoboCup Rescue map folders: ``map/map.gml``, ``map/scenario.xml``, ``config/*.cfg``.

A RoboCup Rescue map folder (``maps/<name>/`` of the public server repository
roborescue/rcrs-server: ``kobe``, ``vc``, ``paris``, ``berlin``, ``sakae``, ...) holds

- ``map/map.gml``: the map in the server's GML dialect (root ``rcr:map``, namespace
  ``urn:roborescue:map:gml``): ``rcr:nodelist`` of ``gml:Node`` (``gml:id``, a
  ``gml:pointProperty/gml:Point/gml:coordinates`` text ``"x,y"`` in metres),
  ``rcr:edgelist`` of ``gml:Edge`` (two ``gml:directedNode``, orientation ``-`` the
  start node and ``+`` the end node, ``xlink:href="#id"``), ``rcr:buildinglist`` /
  ``rcr:roadlist`` / ``rcr:spacelist`` of shapes, each one ``gml:Face`` of
  ``gml:directedEdge`` (orientation ``+`` walks the edge from start to end, ``-`` the
  other way; ``rcr:neighbour`` the id of the shape on the other side, an opening).
  A building's face carries ``rcr:floors`` (default 1), ``rcr:buildingcode`` (0
  wood, 1 steel frame, 2 reinforced concrete; default 0), ``rcr:importance``
  (default 1) and ``rcr:capacity`` (default 0). This is how the server reads it:
  ``modules/maps/src/maps/gml/formats/RobocupFormat.java`` (``readNodes``,
  ``readEdges``, ``readBuildings``, ``readRoads``, ``readSpaces`` and the defaults of
  its ``readInt`` calls), namespaces from ``modules/maps/src/maps/gml/formats/Common.java``.
- ``map/scenario.xml``: root ``scenario:scenario`` (namespace
  ``urn:roborescue:map:scenario``) with elements ``refuge`` (``bedCapacity``,
  ``refillCapacity``), ``fire``, ``hydrant``, ``gasstation``, ``civilian``,
  ``firebrigade``, ``policeforce``, ``ambulanceteam``, ``firestation``,
  ``policeoffice``, ``ambulancecentre``, each with a ``location`` (a shape id), read
  as ``modules/gis2/src/gis2/GisScenario.java`` (``read``) does. A refuge without
  ``bedCapacity`` gets ``gis.map.refuge.default-bedCapacity`` (1000).
- ``config/kernel.cfg`` and the files it ``!include``-s: ``key: value`` lines (``#``
  starts a comment; ``key = value`` and ``key +: value`` append to an existing
  value), as ``modules/rescuecore2/src/rescuecore2/config/Config.java``
  (``readWithContext``, ``LineType``) reads them. Without a ``kernel.cfg`` every
  ``*.cfg`` of the folder is read, in name order.

Everything here is plain parsing (the standard library's :mod:`xml.etree.ElementTree`);
:mod:`mjrescue.models.rescue.map_city` turns it into a city. Bad input is one
:class:`MapFormatError` line naming the file, the element and what to do.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

RCR_NS = "urn:roborescue:map:gml"
GML_NS = "http://www.opengis.net/gml"
XLINK_NS = "http://www.w3.org/1999/xlink"
SCENARIO_NS = "urn:roborescue:map:scenario"

_GML_ID = f"{{{GML_NS}}}id"
_HREF = f"{{{XLINK_NS}}}href"

#: scenario.xml element names read (``GisScenario.read``), in the server's order
SCENARIO_KINDS = ("refuge", "hydrant", "gasstation", "civilian", "firebrigade", "policeforce",
                  "ambulanceteam", "firestation", "policeoffice", "ambulancecentre", "fire")

WHERE_TO_GET = ("RoboCup Rescue maps come with the server: git clone "
                "https://github.com/roborescue/rcrs-server and pass a folder of its maps/ "
                "(e.g. rcrs-server/maps/kobe)")


class MapFormatError(ValueError):
    """A map folder or file the readers cannot use (the message says where and why)."""


@dataclass(frozen=True)
class GMLShape:
    """One ``rcr:building`` / ``rcr:road`` / ``rcr:space``: its face's directed edges."""

    id: int
    edges: tuple[int, ...]
    """Edge ids in the face's order."""
    forward: tuple[bool, ...]
    """Orientation ``+`` (walk the edge start -> end) of each directed edge."""
    neighbours: tuple[int | None, ...]
    """``rcr:neighbour`` of each directed edge (``None``: a wall)."""
    floors: int = 1
    code: int = 0
    importance: int = 1
    capacity: int = 0


@dataclass(frozen=True)
class GMLMap:
    """The contents of a ``map.gml`` as the server reads it."""

    nodes: dict[int, tuple[float, float]]
    """Node id -> ``(x, y)`` in metres, as written."""
    edges: dict[int, tuple[int, int]]
    """Edge id -> ``(start node, end node)``."""
    buildings: tuple[GMLShape, ...]
    roads: tuple[GMLShape, ...]
    spaces: tuple[GMLShape, ...] = ()

    def shape_points(self, s: GMLShape) -> list[tuple[float, float]]:
        """The apexes of ``s``: the start of each directed edge in face order
        (``GMLShape.getUnderlyingCoordinates`` / ``GMLDirectedEdge.getStartCoordinates``)."""
        out = []
        for e, fwd in zip(s.edges, s.forward):
            a, b = self.edges[e]
            out.append(self.nodes[a if fwd else b])
        return out

    def edge_points(self, s: GMLShape, k: int) -> tuple[tuple[float, float], tuple[float, float]]:
        """Start and end of directed edge ``k`` of ``s`` (in its orientation)."""
        a, b = self.edges[s.edges[k]]
        if not s.forward[k]:
            a, b = b, a
        return self.nodes[a], self.nodes[b]


@dataclass(frozen=True)
class Scenario:
    """``scenario.xml``: shape ids per kind (lists keep the file's order and repeats)."""

    locations: dict[str, tuple[int, ...]] = field(default_factory=dict)
    """Kind (:data:`SCENARIO_KINDS`) -> shape ids, in file order."""
    bed_capacity: dict[int, int] = field(default_factory=dict)
    """Refuge id -> beds."""
    refill_capacity: dict[int, int] = field(default_factory=dict)
    """Refuge id -> ``refillCapacity``."""

    def get(self, kind: str) -> tuple[int, ...]:
        return self.locations.get(kind, ())


def _fail(path, what: str) -> MapFormatError:
    return MapFormatError(f"{path}: {what}")


def _int(value: str | None, path, what: str) -> int:
    try:
        return int(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise _fail(path, f"{what} must be an integer, got {value!r}") from None


def _href(el, path, what: str) -> int:
    href = el.get(_HREF)
    if not href or not href.startswith("#"):
        raise _fail(path, f"{what} has no xlink:href=\"#id\"")
    return _int(href[1:], path, f"{what} xlink:href")


def _read_shapes(root, list_tag: str, item_tag: str, path, building: bool) -> tuple:
    out = []
    for lst in root.findall(f"{{{RCR_NS}}}{list_tag}"):
        for el in lst.findall(f"{{{RCR_NS}}}{item_tag}"):
            sid = _int(el.get(_GML_ID), path, f"rcr:{item_tag} gml:id")
            face = el.find(f"{{{GML_NS}}}Face")
            if face is None:
                raise _fail(path, f"rcr:{item_tag} {sid} has no gml:Face")
            edges, fwd, nbr = [], [], []
            for d in face.findall(f"{{{GML_NS}}}directedEdge"):
                edges.append(_href(d, path, f"a directed edge of {item_tag} {sid}"))
                o = d.get("orientation")
                if o not in ("+", "-"):
                    raise _fail(path, f"a directed edge of {item_tag} {sid} has orientation "
                                      f"{o!r} (expected '+' or '-')")
                fwd.append(o == "+")
                n = d.get(f"{{{RCR_NS}}}neighbour")
                nbr.append(None if n is None else _int(n, path, f"rcr:neighbour of {sid}"))
            if not edges:
                raise _fail(path, f"rcr:{item_tag} {sid} has no edges")
            kw = {}
            if building:  # RobocupFormat.readBuildings: readInt(face, ..., default)
                for key, name, default in (("floors", "floors", 1), ("code", "buildingcode", 0),
                                           ("importance", "importance", 1),
                                           ("capacity", "capacity", 0)):
                    v = face.get(f"{{{RCR_NS}}}{name}")
                    kw[key] = default if v is None else _int(v, path, f"rcr:{name} of {sid}")
            out.append(GMLShape(sid, tuple(edges), tuple(fwd), tuple(nbr), **kw))
    return tuple(out)


def read_gml(path: str | Path) -> GMLMap:
    """Read a server ``map.gml`` (see the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise MapFormatError(f"{path}: no such file; {WHERE_TO_GET}")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise _fail(path, f"not well-formed XML ({e})") from None
    if root.tag != f"{{{RCR_NS}}}map":
        raise _fail(path, f"root element is {root.tag!r}, not rcr:map of namespace {RCR_NS} "
                          "(only the RoboCup Rescue GML format is read)")
    nodes: dict[int, tuple[float, float]] = {}
    for lst in root.findall(f"{{{RCR_NS}}}nodelist"):
        for el in lst.findall(f"{{{GML_NS}}}Node"):
            nid = _int(el.get(_GML_ID), path, "gml:Node gml:id")
            c = el.find(f"{{{GML_NS}}}pointProperty/{{{GML_NS}}}Point/{{{GML_NS}}}coordinates")
            if c is None or not c.text or "," not in c.text:
                raise _fail(path, f"gml:Node {nid} has no gml:coordinates \"x,y\"")
            xs, ys = c.text.split(",", 1)
            try:
                nodes[nid] = (float(xs), float(ys))
            except ValueError:
                raise _fail(path, f"gml:Node {nid}: coordinates {c.text!r} are not "
                                  "\"x,y\" numbers") from None
    edges: dict[int, tuple[int, int]] = {}
    for lst in root.findall(f"{{{RCR_NS}}}edgelist"):
        for el in lst.findall(f"{{{GML_NS}}}Edge"):
            eid = _int(el.get(_GML_ID), path, "gml:Edge gml:id")
            start = end = None
            for d in el.findall(f"{{{GML_NS}}}directedNode"):
                o = d.get("orientation")
                if o == "-":
                    if start is not None:
                        raise _fail(path, f"gml:Edge {eid} has two start nodes")
                    start = _href(d, path, f"the start node of edge {eid}")
                elif o == "+":
                    if end is not None:
                        raise _fail(path, f"gml:Edge {eid} has two end nodes")
                    end = _href(d, path, f"the end node of edge {eid}")
            if start is None or end is None:
                raise _fail(path, f"gml:Edge {eid} needs a '-' (start) and a '+' (end) node")
            for n in (start, end):
                if n not in nodes:
                    raise _fail(path, f"gml:Edge {eid} refers to node {n}, which is not in "
                                      "the node list")
            edges[eid] = (start, end)
    buildings = _read_shapes(root, "buildinglist", "building", path, True)
    roads = _read_shapes(root, "roadlist", "road", path, False)
    spaces = _read_shapes(root, "spacelist", "space", path, False)
    for s in buildings + roads + spaces:
        for e in s.edges:
            if e not in edges:
                raise _fail(path, f"shape {s.id} refers to edge {e}, which is not in the "
                                  "edge list")
    if not buildings:
        raise _fail(path, "the map has no rcr:building")
    return GMLMap(nodes, edges, buildings, roads, spaces)


def read_scenario(path: str | Path, default_beds: int = 1000,
                  default_refill: int = 1000) -> Scenario:
    """Read a server ``scenario.xml`` (see the module docstring); an absent file is an
    empty scenario (the server applies none)."""
    path = Path(path)
    if not path.is_file():
        return Scenario()
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise _fail(path, f"not well-formed XML ({e})") from None
    if root.tag != f"{{{SCENARIO_NS}}}scenario":
        raise _fail(path, f"root element is {root.tag!r}, not scenario:scenario of "
                          f"namespace {SCENARIO_NS}")
    loc_attr = f"{{{SCENARIO_NS}}}location"
    locations: dict[str, list[int]] = {k: [] for k in SCENARIO_KINDS}
    beds, refill = {}, {}
    for kind in SCENARIO_KINDS:
        for el in root.findall(f"{{{SCENARIO_NS}}}{kind}"):
            loc = _int(el.get(loc_attr), path, f"scenario:{kind} scenario:location")
            locations[kind].append(loc)
            if kind == "refuge":
                b = el.get(f"{{{SCENARIO_NS}}}bedCapacity")
                r = el.get(f"{{{SCENARIO_NS}}}refillCapacity")
                beds[loc] = default_beds if b is None else _int(b, path, "bedCapacity")
                refill[loc] = default_refill if r is None else _int(r, path, "refillCapacity")
    return Scenario({k: tuple(v) for k, v in locations.items() if v}, beds, refill)


_INCLUDE = re.compile(r"^!include\s*(.*)")
_ADDITIVE = re.compile(r"^([^+]*)(?:\+:|=)(.*)")
_NORMAL = re.compile(r"^([^:=]*)(?::|=)(.*)")


def _read_cfg_file(path: Path, out: dict[str, str], seen: set) -> None:
    path = path.resolve()
    if path in seen:
        return
    seen.add(path)
    for n, raw in enumerate(path.read_text(errors="replace").splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        m = _INCLUDE.match(line)
        if m:
            inc = path.parent / m.group(1).strip()
            if not inc.is_file():
                raise _fail(path, f"line {n}: !include {m.group(1).strip()}: no such file")
            _read_cfg_file(inc, out, seen)
            continue
        m = _ADDITIVE.match(line)
        if m:
            key, value = m.group(1).strip(), m.group(2).strip()
            if key and value:
                out[key] = f"{out[key]} {value}" if out.get(key) else value
            continue
        m = _NORMAL.match(line)
        if m:
            key, value = m.group(1).strip(), m.group(2).strip()
            if key and value:
                out[key] = value


def read_config(folder: str | Path) -> dict[str, str]:
    """``key -> value`` texts of a map's ``config`` folder (see the module docstring);
    an absent folder gives ``{}``."""
    folder = Path(folder)
    out: dict[str, str] = {}
    if not folder.is_dir():
        return out
    kernel = folder / "kernel.cfg"
    files = [kernel] if kernel.is_file() else sorted(folder.glob("*.cfg"))
    seen: set = set()
    for f in files:
        _read_cfg_file(f, out, seen)
    return out


@dataclass(frozen=True)
class MapFolder:
    """Where a map folder's files are: ``<folder>/map/map.gml`` (or ``<folder>/map.gml``),
    ``scenario.xml`` beside it, ``<folder>/config``."""

    root: Path
    gml: Path
    scenario: Path
    config: Path

    @classmethod
    def find(cls, folder: str | Path) -> MapFolder:
        root = Path(folder).expanduser()
        for gml_dir in (root / "map", root):
            gml = gml_dir / "map.gml"
            if gml.is_file():
                base = root if gml_dir == root / "map" else root.parent
                config = base / "config"
                return cls(root, gml, gml_dir / "scenario.xml", config)
        raise MapFormatError(f"{root}: no map/map.gml (nor map.gml) in this folder; "
                             f"{WHERE_TO_GET}")
