"""Write ``tiny/``: a four-building, four-road map in the RoboCup Rescue server's GML format.

The project's own test map for :mod:`mjrescue.models.rescue.gml` and
:mod:`mjrescue.models.rescue.map_city` (``tests/rescue/test_rescue_gml.py`` checks it
against values computed by hand). Run ``python tests/data/rescue_gml/make_tiny_map.py``
to write it again; the output is committed.

Plan (metres, before the offset ``OFFSET`` every coordinate gets in the file)::

    y
    60 |                    R2
       |                   +--+
    44 |                   |  |B4------+
       |     B2            |  |        \\
    30 |    /  \\           |  |B4-------+
    26 +---+----+----------+--+---------+   R3
       |  R1a      |   R1b               |>
    20 +--+----+---+------+----+---------+
       |B1 |   |        |  B3 (refuge) |
    12 |   +---+        |              |
     4 +---+            +--------------+
       0   10   20  30  35   46   60   75   x

B1 is an L (not convex), B2 a triangle with one apex off the millimetre grid, B3 a
rectangle with a door in its top wall, B4 a trapezoid; R3 is a quadrilateral. An
edge two areas share becomes an opening (``rcr:neighbour`` on both sides).
"""

from __future__ import annotations

from pathlib import Path

OFFSET = (1000.25, 2000.75)
"""Added to every coordinate: the server moves the smallest node to the origin."""

BUILDINGS = {
    # id: (ring, floors, building code, importance)
    201: ([(2, 4), (20, 4), (20, 12), (10, 12), (10, 20), (2, 20)], 2, 0, 1),
    202: ([(5, 26), (25, 26), (15.0007, 40.0009)], 1, 1, 1),
    203: ([(35, 5), (55, 5), (55, 20), (50, 20), (40, 20), (35, 20)], 3, 2, 1),
    204: ([(46, 30), (58, 30), (62, 44), (46, 44)], 1, 0, 3),
}
ROADS = {
    301: [(0, 20), (2, 20), (10, 20), (30, 20), (30, 26), (25, 26), (5, 26), (0, 26)],
    302: [(30, 20), (40, 20), (50, 20), (60, 20), (60, 26), (46, 26), (40, 26), (30, 26)],
    303: [(40, 26), (46, 26), (46, 30), (46, 44), (46, 60), (40, 60)],
    304: [(60, 20), (75, 15), (75, 31), (60, 26)],
}
SCENARIO = """<?xml version="1.0" encoding="UTF-8"?>

<scenario:scenario xmlns:scenario="urn:roborescue:map:scenario">
  <scenario:refuge scenario:location="203" scenario:bedCapacity="7" />
  <scenario:fire scenario:location="201" />
  <scenario:hydrant scenario:location="304" />
  <scenario:civilian scenario:location="201" />
  <scenario:civilian scenario:location="201" />
  <scenario:civilian scenario:location="202" />
  <scenario:civilian scenario:location="303" />
  <scenario:firebrigade scenario:location="301" />
  <scenario:firebrigade scenario:location="303" />
  <scenario:policeforce scenario:location="302" />
  <scenario:ambulanceteam scenario:location="304" />
</scenario:scenario>
"""
CONFIG = {
    "kernel.cfg": "!include common.cfg\n!include gis.cfg\n!include resq-fire.cfg\n",
    "common.cfg": "# Random seed for all components\nrandom.seed: 3\n",
    "gis.cfg": ("gis.map.floor-placement.random : false\n"
                "gis.map.building-code-placement.random = false\n"),
    "resq-fire.cfg": ("!include common.cfg\n"
                      "resq-fire.water_capacity:20000\n"
                      "resq-fire.water_refill_rate:2000\n"
                      "resq-fire.water_hydrant_refill_rate: 700\n"
                      "resq-fire.water_distance:40000\n"
                      "resq-fire.max_extinguish_power_sum:4000\n"
                      "resq-fire.burn-rate-average: 0.16   # a comment\n"
                      "resq-fire.burn-rate-variance: 0.02\n"
                      "resq-fire.gamma:0.2\n"
                      "resq-fire.wooden_capacity:1.1\nresq-fire.steel_capacity:1.0\n"
                      "resq-fire.concrete_capacity:1.5\n"
                      "resq-fire.wooden_energy:2400.0\nresq-fire.steel_energy:800.0\n"
                      "resq-fire.concrete_energy:350.0\n"
                      "resq-fire.wooden_ignition:47.0\nresq-fire.steel_ignition:47.0\n"
                      "resq-fire.concrete_ignition:47.0\n"
                      "resq-fire.cell_size:5000\n"
                      "resq-fire.ray_rate: 0.0025\n"
                      "resq-fire.max_ray_distance: 200000\n"),
}


def write(root: Path) -> None:
    nodes: dict[tuple[float, float], int] = {}
    edges: dict[frozenset, tuple[int, int, int]] = {}  # {a, b} -> (id, start, end)
    users: dict[int, list[int]] = {}  # edge id -> shapes using it

    def node(p):
        if p not in nodes:
            nodes[p] = len(nodes)
        return nodes[p]

    def face(sid, ring):
        out = []
        for k in range(len(ring)):
            a, b = node(ring[k]), node(ring[(k + 1) % len(ring)])
            key = frozenset((a, b))
            if key not in edges:
                edges[key] = (100 + len(edges), a, b)
            eid, s, _ = edges[key]
            users.setdefault(eid, []).append(sid)
            out.append((eid, "+" if s == a else "-"))
        return out

    faces = {sid: face(sid, ring) for sid, (ring, *_rest) in BUILDINGS.items()}
    faces.update({sid: face(sid, ring) for sid, ring in ROADS.items()})
    root_tag = ('<rcr:map xmlns:rcr="urn:roborescue:map:gml" '
                'xmlns:gml="http://www.opengis.net/gml" xmlns:xlink="http://www.w3.org/1999/xlink">')
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "", root_tag, "  <rcr:nodelist>"]
    for (x, y), nid in nodes.items():
        coords = f"{x + OFFSET[0]:.4f},{y + OFFSET[1]:.4f}"
        lines += [f'    <gml:Node gml:id="{nid}">', "      <gml:pointProperty>",
                  "        <gml:Point>", f"          <gml:coordinates>{coords}</gml:coordinates>",
                  "        </gml:Point>", "      </gml:pointProperty>", "    </gml:Node>"]
    lines += ["  </rcr:nodelist>", "  <rcr:edgelist>"]
    for eid, a, b in edges.values():
        lines += [f'    <gml:Edge gml:id="{eid}">',
                  f'      <gml:directedNode orientation="-" xlink:href="#{a}"/>',
                  f'      <gml:directedNode orientation="+" xlink:href="#{b}"/>',
                  "    </gml:Edge>"]
    lines.append("  </rcr:edgelist>")

    def shape(tag, sid, attrs=""):
        out = [f'    <rcr:{tag} gml:id="{sid}">', f"      <gml:Face{attrs}>"]
        for eid, o in faces[sid]:
            other = [u for u in users[eid] if u != sid]
            nb = f' rcr:neighbour="{other[0]}"' if other else ""
            out.append(f'        <gml:directedEdge orientation="{o}" xlink:href="#{eid}"{nb}/>')
        return out + ["      </gml:Face>", f"    </rcr:{tag}>"]

    lines.append("  <rcr:buildinglist>")
    for sid, (_ring, floors, code, imp) in BUILDINGS.items():
        lines += shape("building", sid, f' rcr:floors="{floors}" rcr:buildingcode="{code}" '
                                        f'rcr:importance="{imp}"')
    lines += ["  </rcr:buildinglist>", "  <rcr:roadlist>"]
    for sid in ROADS:
        lines += shape("road", sid)
    lines += ["  </rcr:roadlist>", "</rcr:map>", ""]
    (root / "map").mkdir(parents=True, exist_ok=True)
    (root / "config").mkdir(parents=True, exist_ok=True)
    (root / "map" / "map.gml").write_text("\n".join(lines))
    (root / "map" / "scenario.xml").write_text(SCENARIO)
    for name, text in CONFIG.items():
        (root / "config" / name).write_text(text)


if __name__ == "__main__":
    write(Path(__file__).resolve().parent / "tiny")
