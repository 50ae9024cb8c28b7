"""The evacuation study's layouts (multi-agent evacuation study), each ONE :class:`Scene`.

The grid (:func:`mjrescue.models.evacuation.grid.rasterize`) and the MJCF
(:func:`mjrescue.models.builder.build_scene`) are both derived from these; no
layout is typed twice. Metres, 1 m = one grid cell, origin at the lower left.

============  ===========  ==========================================================
name          size (m)     what
============  ===========  ==========================================================
``simple``    10 x 10      study 1: one 2 x 3 threat with a one-cell danger ring,
                           start lower left, exit upper right
``complex``   20 x 10      study 1: three 2 x 3 threats with danger rings
``study2``    10 x 10      study 2: a 1-cell obstacle circling a 9 x 9-cell square
                           path (cells 1..9), start lower left, exit upper right (9, 9)
``study2_centre`` 10 x 10  the same with the target at the centre (5, 5)
``airport_pier``      32 x 20  terminal: check-in hall, security lanes, one pier
                               concourse with gate lounges on both sides
``airport_linear``    32 x 20  terminal: linear concourse, gates along the north
                               wall, baggage hall, two security checkpoints
``airport_satellite`` 32 x 20  terminal: main building, a connector corridor and a
                               satellite with gates, exit upper right
============  ===========  ==========================================================

Threat placement is drawn from ``numpy.random.default_rng(seed)`` ("placed
randomly in the middle of the room"); ``seed=0`` is the canonical layout every
report uses. The airports' moving threat gets a start here for the MJCF; the grid
env draws a fresh random start each episode from its own generator.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import numpy as np

from ..scene import (
    AgentStart,
    Arena,
    BoxObstacle,
    Exit,
    Scene,
    Threat,
    ThreatMotion,
    Wall,
)

THREAT_HALF = (1.0, 1.5)  # a 2 x 3-cell threat
DANGER_RING = 1.0


def _starts(x: float = 0.5, y: float = 0.5, n: int = 2) -> tuple[AgentStart, ...]:
    # All agents start in the same cell; in the MJCF they sit a little apart.
    offs = np.linspace(-0.2, 0.2, n) if n > 1 else np.zeros(1)
    return tuple(AgentStart(f"agent_{i}", x, y + float(o)) for i, o in enumerate(offs))


def _static_safe_path_exists(w: int, h: int, blocked: np.ndarray, start, goal) -> bool:
    seen = np.zeros_like(blocked)
    q = deque([start])
    seen[start[1], start[0]] = True
    while q:
        x, y = q.popleft()
        if (x, y) == goal:
            return True
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                x2, y2 = x + dx, y + dy
                if 0 <= x2 < w and 0 <= y2 < h and not seen[y2, x2] and not blocked[y2, x2]:
                    seen[y2, x2] = True
                    q.append((x2, y2))
    return False


def _place_threats(w: int, h: int, n: int, seed: int, start, goal) -> tuple[Threat, ...]:
    """``n`` static 2 x 3 threats in the middle of a ``w x h`` room, seeded, a safe path kept."""
    rng = np.random.default_rng(seed)
    tw, th = int(2 * THREAT_HALF[0]), int(2 * THREAT_HALF[1])
    m = int(DANGER_RING)
    for _ in range(1000):
        danger = np.zeros((h, w), dtype=bool)
        cells = []
        for _k in range(n):
            # lower-left cell so that the danger ring stays inside the room and off its edge row
            x0 = int(rng.integers(m + 1, w - tw - m - 1 + 1))
            y0 = int(rng.integers(m + 1, h - th - m - 1 + 1))
            cells.append((x0, y0))
            danger[max(y0 - m, 0): y0 + th + m, max(x0 - m, 0): x0 + tw + m] = True
        if danger[start[1], start[0]] or danger[goal[1], goal[0]]:
            continue
        cores_overlap = len({c for c in cells}) < n
        if cores_overlap or not _static_safe_path_exists(w, h, danger, start, goal):
            continue
        return tuple(
            Threat(f"threat_{k}", x0 + THREAT_HALF[0], y0 + THREAT_HALF[1], *THREAT_HALF,
                   danger_margin=DANGER_RING)
            for k, (x0, y0) in enumerate(cells)
        )
    raise RuntimeError("could not place threats with a safe path")  # pragma: no cover


def simple_room(seed: int = 0, n_agents: int = 2) -> Scene:
    """Study 1, simple: 10 x 10 m, one 2 x 3 threat with a one-cell danger ring."""
    return Scene(
        name="evac_simple",
        arena=Arena(10.0, 10.0),
        threats=_place_threats(10, 10, 1, seed, (0, 0), (9, 9)),
        exits=(Exit("exit_0", 9.5, 9.5, 0.5, 0.5),),
        agents=_starts(n=n_agents),
    )


def complex_room(seed: int = 0, n_agents: int = 2) -> Scene:
    """Study 1, complex: 20 x 10 m (x by y), three 2 x 3 threats with danger rings."""
    return Scene(
        name="evac_complex",
        arena=Arena(20.0, 10.0),
        threats=_place_threats(20, 10, 3, seed, (0, 0), (19, 9)),
        exits=(Exit("exit_0", 19.5, 9.5, 0.5, 0.5),),
        agents=_starts(n=n_agents),
    )


def _study2_scene(seed: int, n_agents: int, exit_cell: tuple[int, int], name: str) -> Scene:
    corners = ((1.5, 1.5), (9.5, 1.5), (9.5, 9.5), (1.5, 9.5))
    k = int(np.random.default_rng(seed).integers(4))
    corners = corners[k:] + corners[:k]
    ex, ey = exit_cell
    return Scene(
        name=name,
        arena=Arena(10.0, 10.0),
        threats=(
            Threat("obstacle_0", corners[0][0], corners[0][1], 0.5, 0.5, danger_margin=0.0,
                   motion=ThreatMotion("path", waypoints=corners, speed=1.0)),
        ),
        exits=(Exit("exit_0", ex + 0.5, ey + 0.5, 0.5, 0.5),),
        agents=_starts(n=n_agents),
    )


def study2_room(seed: int = 0, n_agents: int = 2) -> Scene:
    """Study 2: 10 x 10 m, a 1-cell obstacle on a closed 9 x 9-cell square path.

    The obstacle's centre runs through the cell centres 1.5 .. 9.5 m (cells 1..9 on
    each side, 32 cells round), counter-clockwise, one cell per step, starting at a
    seeded corner of the square. The agents start in the corner cell (0, 0) ("two
    agents starting at the entrance of a room"); the exit (the study's green "target
    point") is the opposite corner cell (9, 9): an exit lies on the room's edge, study
    1's exit is at the upper right, and the study's heat maps show "the agent followed
    the diagonal route to evacuate". The exit is a corner of the obstacle's square, so
    the diagonal crosses its track at (1, 1) and (9, 9). A collision (the agent and the
    obstacle in one cell) sends the agent back to its start.
    """
    return _study2_scene(seed, n_agents, (9, 9), "evac_study2")


def study2_centre_room(seed: int = 0, n_agents: int = 2) -> Scene:
    """:func:`study2_room` with the exit at the centre cell (5, 5), inside the obstacle's
    square (the earlier reading of study 2's target; every path crosses the track)."""
    return _study2_scene(seed, n_agents, (5, 5), "evac_study2_centre")


# ------------------------------------------------------------------ airport terminals
# Interior walls are 1 m thick and run through cell centres (x = k + 0.5), and box edges
# lie on cell borders, so the grid and the MJCF agree cell for cell. Doors are gaps of at
# least one cell.


def _hwall(name: str, y: float, x0: float, x1: float) -> Wall:
    """A horizontal wall through the row of cell centres ``y`` covering cells x0 .. x1-1."""
    return Wall(name, x0, y, x1, y, thickness=1.0, height=1.0)


def _vwall(name: str, x: float, y0: float, y1: float) -> Wall:
    return Wall(name, x, y0, x, y1, thickness=1.0, height=1.0)


def _random_threat(name: str, x: float, y: float) -> Threat:
    # A 1-cell threat with the study's one-cell danger ring, moving in a random
    # direction (one of the 8 neighbouring cells) each step.
    return Threat(name, x, y, 0.5, 0.5, danger_margin=1.0,
                  motion=ThreatMotion("random", speed=1.0))


def _free_threat_start(walls, boxes, w, h, seed) -> tuple[float, float]:
    rng = np.random.default_rng(seed)
    from .grid import rasterize  # local: grid imports scene only

    probe = rasterize(Scene("probe", Arena(float(w), float(h)), walls=walls, boxes=boxes))
    free = np.argwhere(~probe.blocked)
    while True:
        y, x = free[rng.integers(len(free))]
        if x + y > 8 and not (x > w - 4 and y > h - 4):
            return x + 0.5, y + 0.5


def _airport_scene(name: str, W: int, H: int, walls, boxes, threat_seed: int,
                   n_agents: int) -> Scene:
    """A terminal: its walls and boxes, a random threat at a free seeded place, the
    exit at the upper right, robots at the lower left."""
    tx, ty = _free_threat_start(walls, boxes, W, H, threat_seed)
    return Scene(
        name=name,
        arena=Arena(float(W), float(H), wall_height=1.0),
        walls=walls,
        boxes=boxes,
        threats=(_random_threat("threat_0", tx, ty),),
        exits=(Exit("exit_0", W - 0.5, H - 0.5, 0.5, 0.5),),
        agents=_starts(n=n_agents),
    )


def airport_pier(seed: int = 0, n_agents: int = 2) -> Scene:
    """A pier terminal: landside hall (south), security lanes, a pier with gates (north)."""
    W, H = 32, 20
    walls = (
        # security line between the landside hall (y < 7) and airside (y > 7): four lanes
        _hwall("sec_wall_w", 7.5, 0, 12), _hwall("sec_wall_e", 7.5, 20, 32),
        _vwall("lane_div_0", 13.5, 5, 8), _vwall("lane_div_1", 15.5, 5, 8),
        _vwall("lane_div_2", 17.5, 5, 8), _hwall("sec_wall_c", 7.5, 19, 20),
        # pier: a north-south concourse x 12..20 with gate lounges either side
        _vwall("pier_w_0", 11.5, 8, 11), _vwall("pier_w_1", 11.5, 13, 16),
        _vwall("pier_w_2", 11.5, 18, 20),
        _vwall("pier_e_0", 20.5, 8, 10), _vwall("pier_e_1", 20.5, 12, 15),
        _vwall("pier_e_2", 20.5, 17, 20),
        # gate lounge separators
        _hwall("gate_w_sep_0", 12.5, 0, 11), _hwall("gate_w_sep_1", 16.5, 3, 11),
        _hwall("gate_e_sep_0", 11.5, 21, 29), _hwall("gate_e_sep_1", 15.5, 21, 32),
    )
    boxes = (
        BoxObstacle("checkin_0", 4.0, 3.5, 2.0, 0.5), BoxObstacle("checkin_1", 9.0, 3.5, 2.0, 0.5),
        BoxObstacle("checkin_2", 24.0, 3.5, 2.0, 0.5),
        BoxObstacle("checkin_3", 29.0, 3.5, 2.0, 0.5),
        BoxObstacle("xray_0", 14.5, 6.0, 0.5, 1.0), BoxObstacle("xray_1", 16.5, 6.0, 0.5, 1.0),
        BoxObstacle("seats_w", 5.0, 10.5, 3.0, 0.5), BoxObstacle("seats_e", 26.0, 9.5, 3.0, 0.5),
        BoxObstacle("shop_0", 16.0, 12.0, 1.0, 1.0),
    )
    return _airport_scene("evac_airport_pier", W, H, walls, boxes, seed, n_agents)


def airport_linear(seed: int = 0, n_agents: int = 2) -> Scene:
    """A linear terminal: baggage hall and check-in south, two checkpoints, gates north."""
    W, H = 32, 20
    walls = (
        # landside / airside line with two security checkpoints (lanes at x 6-9 and 22-25)
        _hwall("sec_wall_0", 9.5, 0, 6), _hwall("sec_wall_1", 9.5, 10, 22),
        _hwall("sec_wall_2", 9.5, 26, 32),
        _vwall("cp0_div", 7.5, 7, 10), _vwall("cp1_div", 23.5, 7, 10),
        # baggage hall walled off in the south-east, door on its west side
        _vwall("bag_w", 18.5, 0, 2), _vwall("bag_w2", 18.5, 4, 7), _hwall("bag_n", 6.5, 18, 30),
        # gates along the north wall: lounges separated by walls, open to the concourse
        *(_vwall(f"gate_sep_{k}", x, 15, 20) for k, x in enumerate((5.5, 11.5, 17.5, 23.5))),
        _hwall("gate_front_0", 14.5, 0, 3), _hwall("gate_front_1", 14.5, 8, 9),
        _hwall("gate_front_2", 14.5, 14, 15), _hwall("gate_front_3", 14.5, 20, 21),
    )
    boxes = (
        BoxObstacle("checkin_0", 3.0, 4.5, 2.0, 0.5), BoxObstacle("checkin_1", 10.0, 4.5, 2.0, 0.5),
        BoxObstacle("belt_0", 24.0, 3.5, 3.0, 0.5),
        BoxObstacle("xray_0", 6.5, 8.0, 0.5, 1.0), BoxObstacle("xray_1", 24.5, 8.0, 0.5, 1.0),
        BoxObstacle("seats_0", 14.0, 12.5, 3.0, 0.5), BoxObstacle("seats_1", 27.0, 12.5, 2.0, 0.5),
        BoxObstacle("duty_free", 3.0, 12.0, 2.0, 1.0),
    )
    return _airport_scene("evac_airport_linear", W, H, walls, boxes, seed + 1, n_agents)


def airport_satellite(seed: int = 0, n_agents: int = 2) -> Scene:
    """Main building (west), a connector corridor, a satellite with gates (east)."""
    W, H = 32, 20
    walls = (
        # main building: x 0..13, closed to the east except the connector mouth at y 9..11
        _vwall("main_e_0", 13.5, 0, 9), _vwall("main_e_1", 13.5, 12, 20),
        # security inside the main building: a wall at y 6.5 with three lanes
        _hwall("sec_0", 6.5, 0, 3), _hwall("sec_1", 6.5, 4, 6), _hwall("sec_2", 6.5, 7, 9),
        _hwall("sec_3", 6.5, 10, 14),
        # connector corridor x 14..19, y 9..11
        _hwall("conn_s", 8.5, 14, 19), _hwall("conn_n", 12.5, 14, 19),
        # satellite x 19..32 with gate lounges on the north and south sides
        _vwall("sat_w_0", 19.5, 0, 9), _vwall("sat_w_1", 19.5, 12, 20),
        *(_vwall(f"sat_gate_s_{k}", x, 0, 4) for k, x in enumerate((23.5, 27.5))),
        *(_vwall(f"sat_gate_n_{k}", x, 16, 20) for k, x in enumerate((23.5, 27.5))),
        _hwall("sat_core_s", 7.5, 23, 29), _hwall("sat_core_n", 12.5, 22, 28),
    )
    boxes = (
        BoxObstacle("checkin_0", 3.0, 3.5, 2.0, 0.5), BoxObstacle("checkin_1", 9.0, 3.5, 2.0, 0.5),
        BoxObstacle("lounge_0", 6.0, 11.0, 3.0, 1.0), BoxObstacle("shops_0", 5.0, 16.0, 2.0, 1.0),
        BoxObstacle("sat_seats_0", 26.0, 10.5, 2.0, 0.5),
    )
    return _airport_scene("evac_airport_satellite", W, H, walls, boxes, seed + 2, n_agents)


LAYOUTS: dict[str, Callable[..., Scene]] = {
    "simple": simple_room,
    "complex": complex_room,
    "study2": study2_room,
    "study2_centre": study2_centre_room,
    "airport_pier": airport_pier,
    "airport_linear": airport_linear,
    "airport_satellite": airport_satellite,
}
AIRPORTS: tuple[str, ...] = ("airport_pier", "airport_linear", "airport_satellite")


def get_layout(name: str, seed: int = 0, n_agents: int = 2) -> Scene:
    """The scene of layout ``name``; unknown names raise a ``ValueError`` listing the valid ones."""
    if name not in LAYOUTS:
        raise ValueError(f"unknown evacuation layout {name!r}; valid: {', '.join(sorted(LAYOUTS))}")
    return LAYOUTS[name](seed=seed, n_agents=n_agents)
