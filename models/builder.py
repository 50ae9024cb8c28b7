"""Compile a :class:`~mjrescue.models.scene.Scene` into a MuJoCo model.

The builder uses :class:`mujoco.MjSpec` (no XML string templates) and the named
point-mass asset ``models/assets/point_mass.xml``. Every element it creates is
named after the scene element it comes from:

==========================  =====================================================
MJCF name                   what
==========================  =====================================================
``floor``                   the ground plane (visual, no contacts)
``wall_south`` ...          border walls (group 2, static)
``<wall.name>``             interior wall segments (group 2, static)
``<circle.name>``           mocap body + cylinder geom ``<name>/geom`` (group 2)
``<box.name>``              static box geom (group 2)
``<threat.name>``           mocap body + box geom ``<name>/geom`` (group 2)
``<goal.name>``             site (visual)
``<exit.name>``             site (visual)
``<building.name>``         static box geom, height ``floors * floor_height``; a
                            building with a ``footprint`` is a mesh prism (mesh
                            ``<building.name>/mesh``)
``<road.name>``             thin visual box (group 3, no contacts); a road with a
                            ``footprint``: a flat mesh prism ``<road.name>/mesh``
``<refuge.name>``           site; ``<hydrant.name>`` site
``agent_i``                 robot body; joints ``agent_i/slide_x|y``, geom
                            ``agent_i/sphere`` (group 1), actuators
                            ``agent_i/motor_x|y``, range sites ``agent_i/range_k``
``top``                     fixed top-down camera over the arena centre
``agent_i/track``           camera following robot ``i``
==========================  =====================================================

Geom groups drive sensing masks: group 1 holds robots, group 2 everything a robot
senses as an obstacle (walls, circles, boxes, threats, buildings), group 3 purely
visual things. Per-episode changes (circle, threat and robot positions) are data
(``mocap_pos``, ``qpos``) and never recompile the model.

:func:`scene_xml` writes a compiled scene as one MJCF document that MuJoCo and
``dm_control.mjcf`` both read, at the physics step and with the contact parameters
of the model an env steps (``PhysicalParallelEnv.scene_xml``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources

import mujoco
import numpy as np

from .scene import Scene

#: MuJoCo's integrators by their MJCF names
INTEGRATORS = {
    "euler": mujoco.mjtIntegrator.mjINT_EULER,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "rk4": mujoco.mjtIntegrator.mjINT_RK4,
}

AGENT_GROUP = 1
OBSTACLE_GROUP = 2
VISUAL_GROUP = 3

MATERIAL_RGBA = {
    "wood": (0.72, 0.55, 0.35, 1.0),
    "steel": (0.55, 0.58, 0.62, 1.0),
    "concrete": (0.78, 0.78, 0.74, 1.0),
}


@dataclass(frozen=True)
class AgentSpec:
    """Physical parameters of the point-mass robot (SI units).

    Under a held control ``u`` (each component in [-1, 1]) a robot's velocity
    obeys ``m dv/dt = gear * u - damping * v``: it approaches the terminal speed
    ``gear * |u| / damping`` with time constant ``mass / damping``. Sampled at a
    control period ``dt`` this is the study's ``v <- beta v + F/m`` with
    ``beta = exp(-damping * dt / mass)``; the default damping 2.88 N s/m with
    mass 1 kg gives ``beta = 0.75`` per 0.1 s, MPE's 0.25 velocity damping.
    """

    mass: float = 1.0
    """kg."""
    radius: float = 0.05
    """m, the sphere's radius."""
    damping: float = 2.88
    """N s/m on each slide joint."""
    gear: float = 1.0
    """N per unit of control."""
    n_rays: int = 8
    """Range sites, evenly spaced over 360 degrees, ray 0 along +x."""

    def __post_init__(self) -> None:
        for key in ("mass", "radius", "damping", "gear"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"AgentSpec.{key} must be > 0, got {value!r}")
        if not isinstance(self.n_rays, int) or self.n_rays < 1:
            raise ValueError(f"AgentSpec.n_rays must be an integer >= 1, got {self.n_rays!r}")

    @property
    def terminal_speed(self) -> float:
        """Speed under a held unit control along one axis, m/s."""
        return self.gear / self.damping

    def ray_directions(self) -> np.ndarray:
        """Unit ray directions, shape ``(n_rays, 3)``, in the plane."""
        ang = 2.0 * np.pi * np.arange(self.n_rays) / self.n_rays
        return np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=1)


@dataclass
class SceneIndex:
    """Ids into a compiled model, looked up by name once."""

    agent_names: tuple[str, ...]
    agent_body: np.ndarray
    agent_geom: np.ndarray
    agent_qpos: np.ndarray  # (n_agents, 2): qpos addresses of slide_x, slide_y
    agent_qvel: np.ndarray  # (n_agents, 2)
    agent_ctrl: np.ndarray  # (n_agents, 2): actuator ids of motor_x, motor_y
    circle_mocap: np.ndarray  # mocap ids, scene.circles order
    circle_geom: np.ndarray
    threat_mocap: np.ndarray
    threat_geom: np.ndarray
    obstacle_geoms: np.ndarray  # all group-2 geoms
    geom_kind: dict[int, str] = field(default_factory=dict)  # geom id -> scene field


def _agent_asset(agent: AgentSpec) -> mujoco.MjSpec:
    path = resources.files("mjrescue.models") / "assets" / "point_mass.xml"
    spec = mujoco.MjSpec.from_file(str(path))
    body = spec.body("agent")
    geom = spec.geom("sphere")
    geom.size = [agent.radius, 0, 0]
    geom.mass = agent.mass
    for jname in ("slide_x", "slide_y"):
        spec.joint(jname).damping = [agent.damping, 0.0, 0.0]
    for aname in ("motor_x", "motor_y"):
        spec.actuator(aname).gear = [agent.gear, 0, 0, 0, 0, 0]
    for k, (dx, dy, _) in enumerate(agent.ray_directions()):
        body.add_site(
            name=f"range_{k}",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[agent.radius * 0.2, 0, 0],
            pos=[0, 0, 0],
            zaxis=[dx, dy, 0.0],
            group=4,
            rgba=[1, 1, 0, 0.5],
        )
    body.add_camera(
        name="track",
        mode=mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM,
        pos=[0.0, -2.0, 3.0],
        xyaxes=[1, 0, 0, 0, 0.83, 0.55],
    )
    return spec


def _box_geom(parent, name, x, y, hx, hy, hz, yaw, rgba, group, collide=True, z=None):
    c, s = math.cos(yaw / 2), math.sin(yaw / 2)
    return parent.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[hx, hy, hz],
        pos=[x, y, hz if z is None else z],
        quat=[c, 0, 0, s],
        rgba=list(rgba),
        group=group,
        contype=1 if collide else 0,
        conaffinity=1 if collide else 0,
        condim=1,
        friction=[0, 0, 0],
    )


def prism_mesh(footprint, height: float) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices, faces)`` of a polygon extruded from z = 0 to ``height``.

    The caps are the polygon's constrained Delaunay triangles
    (:func:`shapely.constrained_delaunay_triangles`, so non-convex plans keep their
    notches; MuJoCo would take a bare vertex list's convex hull), the walls two
    triangles per side; every face winds counter-clockwise seen from outside, as
    MuJoCo's mesh volume and inertia need. An invalid ring (self-crossing) is
    mended with :func:`shapely.make_valid` and its largest part kept.
    """
    import shapely
    from shapely.geometry import Polygon

    poly = Polygon(footprint)
    if not poly.is_valid:
        fixed = shapely.make_valid(poly)
        parts = [p for p in getattr(fixed, "geoms", [fixed]) if p.geom_type == "Polygon"]
        poly = max(parts, key=lambda p: p.area) if parts else poly.convex_hull
    poly = shapely.geometry.polygon.orient(Polygon(poly.exterior), 1.0)
    ring = np.asarray(poly.exterior.coords)[:-1]
    keep = np.any(ring != np.roll(ring, 1, axis=0), axis=1)  # repeated corners once
    ring = ring[keep] if keep.sum() >= 3 else ring
    n = len(ring)
    index = {(float(x), float(y)): k for k, (x, y) in enumerate(ring)}
    verts = np.concatenate([np.c_[ring, np.zeros(n)], np.c_[ring, np.full(n, float(height))]])
    faces = []
    for tri in shapely.constrained_delaunay_triangles(poly).geoms:
        c = np.asarray(tri.exterior.coords)[:3]
        ids = [index.get((float(x), float(y))) for x, y in c]
        if any(i is None for i in ids):
            continue
        cross = (c[1, 0] - c[0, 0]) * (c[2, 1] - c[0, 1]) - (c[1, 1] - c[0, 1]) * (c[2, 0] - c[0, 0])
        if cross == 0:
            continue
        if cross < 0:
            ids = ids[::-1]
        faces.append([ids[0] + n, ids[1] + n, ids[2] + n])  # roof, normal up
        faces.append([ids[2], ids[1], ids[0]])  # floor, normal down
    for k in range(n):  # walls: outward for a counter-clockwise ring
        j = (k + 1) % n
        faces.append([k, j, j + n])
        faces.append([k, j + n, k + n])
    return verts, np.asarray(faces, dtype=np.int64)


def _mesh_geom(spec, parent, name, footprint, x, y, height, rgba, group, collide=True):
    verts, faces = prism_mesh(footprint, height)
    mesh = spec.add_mesh()
    mesh.name = f"{name}/mesh"
    mesh.uservert = (verts - [x, y, 0.0]).ravel().tolist()
    mesh.userface = faces.ravel().tolist()
    return parent.add_geom(
        name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh.name, pos=[x, y, 0.0],
        rgba=list(rgba), group=group, contype=1 if collide else 0,
        conaffinity=1 if collide else 0, condim=1, friction=[0, 0, 0],
    )


def build_spec(
    scene: Scene,
    agent: AgentSpec | None = None,
    *,
    timestep: float = 0.01,
    integrator: str = "implicitfast",
    agent_rgba: tuple[tuple[float, float, float, float], ...] | None = None,
) -> mujoco.MjSpec:
    """The :class:`mujoco.MjSpec` of ``scene`` (not yet compiled).

    ``integrator`` is one of :data:`INTEGRATORS` (MuJoCo's ``option/integrator``)."""
    agent = agent or AgentSpec()
    if not (math.isfinite(timestep) and timestep > 0):
        raise ValueError(f"timestep must be > 0, got {timestep!r}")
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator={integrator!r}; valid: {', '.join(INTEGRATORS)}")
    spec = mujoco.MjSpec()
    spec.modelname = scene.name
    spec.option.timestep = timestep
    spec.option.gravity = [0, 0, -9.81]
    spec.option.integrator = INTEGRATORS[integrator]
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 960
    spec.visual.map.znear = 0.01
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.3, 0.3, 0.3]
    ar = scene.arena
    extent = max(ar.width, ar.height)
    spec.stat.extent = extent
    spec.stat.center = [ar.width / 2, ar.height / 2, 0]
    wb = spec.worldbody

    wb.add_light(name="sun", pos=[ar.width / 2, ar.height / 2, 2 * extent], dir=[0, 0, -1],
                 type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, diffuse=[0.4, 0.4, 0.4],
                 castshadow=0)
    # orthographic top-down view: fovy is the visible height in metres (4:3 frames)
    margin = 2 * ar.wall_thickness + 0.04 * extent
    span = max(ar.height + margin, (ar.width + margin) * 3 / 4)
    if span < 180.0:
        wb.add_camera(name="top", pos=[ar.width / 2, ar.height / 2, 2 * extent + 10],
                      fovy=span, quat=[1, 0, 0, 0],
                      proj=mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC)
    else:
        # MuJoCo caps fovy at 180 even for orthographic cameras: big maps (cities)
        # get a perspective camera high enough to see the whole span
        fov = 45.0
        height = 0.5 * span / math.tan(math.radians(fov / 2)) + 60.0
        wb.add_camera(name="top", pos=[ar.width / 2, ar.height / 2, height], fovy=fov,
                      quat=[1, 0, 0, 0])
    wb.add_geom(
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[ar.width / 2 + ar.wall_thickness, ar.height / 2 + ar.wall_thickness, 0.05],
        pos=[ar.width / 2, ar.height / 2, 0], rgba=[0.85, 0.85, 0.82, 1],
        contype=0, conaffinity=0, group=0,
    )
    wall_rgba = (0.3, 0.3, 0.35, 1.0)
    if ar.border_walls:
        t, h = ar.wall_thickness, ar.wall_height / 2
        W, H = ar.width, ar.height
        for name, x, y, hx, hy in (
            ("wall_south", W / 2, -t / 2, W / 2 + t, t / 2),
            ("wall_north", W / 2, H + t / 2, W / 2 + t, t / 2),
            ("wall_west", -t / 2, H / 2, t / 2, H / 2),
            ("wall_east", W + t / 2, H / 2, t / 2, H / 2),
        ):
            _box_geom(wb, name, x, y, hx, hy, h, 0.0, wall_rgba, OBSTACLE_GROUP)
    for w in scene.walls:
        yaw = math.atan2(w.y1 - w.y0, w.x1 - w.x0)
        _box_geom(wb, w.name, (w.x0 + w.x1) / 2, (w.y0 + w.y1) / 2, w.length / 2,
                  w.thickness / 2, w.height / 2, yaw, wall_rgba, OBSTACLE_GROUP)
    for c in scene.circles:
        body = wb.add_body(name=c.name, pos=[c.x, c.y, c.height / 2], mocap=True)
        body.add_geom(
            name=f"{c.name}/geom", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[c.radius, c.height / 2, 0], rgba=[0.35, 0.35, 0.38, 1],
            group=OBSTACLE_GROUP, contype=1, conaffinity=1, condim=1, friction=[0, 0, 0],
        )
    for b in scene.boxes:
        _box_geom(wb, b.name, b.x, b.y, b.half_x, b.half_y, b.height / 2, b.yaw,
                  (0.45, 0.45, 0.5, 1), OBSTACLE_GROUP)
    for th in scene.threats:
        body = wb.add_body(name=th.name, pos=[th.x, th.y, 0.25], mocap=True)
        body.add_geom(
            name=f"{th.name}/geom", type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[th.half_x, th.half_y, 0.25], rgba=[0.9, 0.25, 0.1, 0.9],
            group=OBSTACLE_GROUP, contype=1 if th.collides else 0,
            conaffinity=1 if th.collides else 0, condim=1, friction=[0, 0, 0],
        )
        if th.danger_margin > 0:
            body.add_geom(
                name=f"{th.name}/danger", type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[th.half_x + th.danger_margin, th.half_y + th.danger_margin, 0.005],
                pos=[0, 0, -0.245], rgba=[1.0, 0.6, 0.2, 0.35],
                group=VISUAL_GROUP, contype=0, conaffinity=0,
            )
    for g in scene.goals:
        wb.add_site(name=g.name, type=mujoco.mjtGeom.mjGEOM_CYLINDER, pos=[g.x, g.y, 0.002],
                    size=[g.radius, 0.002, 0], rgba=[0.1, 0.8, 0.2, 0.8], group=VISUAL_GROUP)
    for e in scene.exits:
        wb.add_site(name=e.name, type=mujoco.mjtGeom.mjGEOM_BOX, pos=[e.x, e.y, 0.002],
                    size=[e.half_x, e.half_y, 0.002], rgba=[0.1, 0.8, 0.2, 0.8],
                    group=VISUAL_GROUP)
    for r in scene.roads:
        if r.footprint:
            _mesh_geom(spec, wb, r.name, r.footprint, r.x0, r.y0, 0.02, (0.35, 0.35, 0.35, 1),
                       VISUAL_GROUP, collide=False)
            continue
        yaw = math.atan2(r.y1 - r.y0, r.x1 - r.x0)
        _box_geom(wb, r.name, (r.x0 + r.x1) / 2, (r.y0 + r.y1) / 2, r.length / 2 + r.width / 2,
                  r.width / 2, 0.01, yaw, (0.35, 0.35, 0.35, 1), VISUAL_GROUP, collide=False)
    for b in scene.buildings:
        rgba = MATERIAL_RGBA[b.material]
        if b.kind == "refuge":
            rgba = (0.3, 0.7, 0.3, 1.0)
        elif b.kind == "fire_station":
            rgba = (0.8, 0.2, 0.2, 1.0)
        if b.footprint:
            _mesh_geom(spec, wb, b.name, b.footprint, b.x, b.y, b.height, rgba, OBSTACLE_GROUP)
            continue
        _box_geom(wb, b.name, b.x, b.y, b.half_x, b.half_y, b.height / 2, b.yaw, rgba,
                  OBSTACLE_GROUP)
    for r in scene.refuges:
        wb.add_site(name=r.name, type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=[r.x, r.y, 0.5],
                    size=[1.0, 0, 0], rgba=[0.2, 0.9, 0.2, 0.8], group=VISUAL_GROUP)
    for h in scene.hydrants:
        wb.add_site(name=h.name, type=mujoco.mjtGeom.mjGEOM_CYLINDER, pos=[h.x, h.y, 0.3],
                    size=[0.3, 0.3, 0], rgba=[0.1, 0.3, 0.9, 1.0], group=VISUAL_GROUP)

    palette = agent_rgba or _agent_palette(len(scene.agents))
    for i, a in enumerate(scene.agents):
        child = _agent_asset(agent)
        child.geom("sphere").rgba = list(palette[i % len(palette)])
        frame = wb.add_frame(pos=[a.x, a.y, 0.0])
        body = frame.attach_body(child.body("agent"), f"{a.name}/", "")
        body.name = a.name
        # slide joints measure world coordinates: qpos == (x, y) of the robot
        spec.joint(f"{a.name}/slide_x").ref = a.x
        spec.joint(f"{a.name}/slide_y").ref = a.y
    return spec


def _agent_palette(n: int) -> tuple[tuple[float, float, float, float], ...]:
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    return tuple(tuple(float(v) for v in cmap(i % 10)) for i in range(max(n, 1)))


def build_scene(scene: Scene, agent: AgentSpec | None = None, *, timestep: float = 0.01,
                integrator: str = "implicitfast") -> tuple[mujoco.MjModel, SceneIndex]:
    """Compile ``scene`` and index its named elements."""
    spec = build_spec(scene, agent, timestep=timestep, integrator=integrator)
    model = spec.compile()
    return model, index_model(model, scene)


def index_model(model: mujoco.MjModel, scene: Scene) -> SceneIndex:
    """Look up every id a task needs, by name."""
    names = tuple(a.name for a in scene.agents)
    obj = mujoco.mjtObj

    def nid(kind, name):
        i = mujoco.mj_name2id(model, kind, name)
        if i < 0:
            raise KeyError(f"model has no {kind.name} named {name!r}")
        return i

    agent_body = np.array([nid(obj.mjOBJ_BODY, n) for n in names], dtype=np.int32)
    agent_geom = np.array([nid(obj.mjOBJ_GEOM, f"{n}/sphere") for n in names], dtype=np.int32)
    jx = [nid(obj.mjOBJ_JOINT, f"{n}/slide_x") for n in names]
    jy = [nid(obj.mjOBJ_JOINT, f"{n}/slide_y") for n in names]
    qpos = np.array([[model.jnt_qposadr[a], model.jnt_qposadr[b]] for a, b in zip(jx, jy)],
                    dtype=np.int32).reshape(-1, 2)
    qvel = np.array([[model.jnt_dofadr[a], model.jnt_dofadr[b]] for a, b in zip(jx, jy)],
                    dtype=np.int32).reshape(-1, 2)
    ctrl = np.array([[nid(obj.mjOBJ_ACTUATOR, f"{n}/motor_x"),
                      nid(obj.mjOBJ_ACTUATOR, f"{n}/motor_y")] for n in names],
                    dtype=np.int32).reshape(-1, 2)
    circle_body = [nid(obj.mjOBJ_BODY, c.name) for c in scene.circles]
    threat_body = [nid(obj.mjOBJ_BODY, t.name) for t in scene.threats]
    geom_kind: dict[int, str] = {}
    for field_name in ("walls", "boxes", "buildings"):
        for e in getattr(scene, field_name):
            geom_kind[nid(obj.mjOBJ_GEOM, e.name)] = field_name
    for side in ("south", "north", "west", "east"):
        i = mujoco.mj_name2id(model, obj.mjOBJ_GEOM, f"wall_{side}")
        if i >= 0:
            geom_kind[i] = "walls"
    circle_geom = np.array([nid(obj.mjOBJ_GEOM, f"{c.name}/geom") for c in scene.circles],
                           dtype=np.int32)
    threat_geom = np.array([nid(obj.mjOBJ_GEOM, f"{t.name}/geom") for t in scene.threats],
                           dtype=np.int32)
    for g in circle_geom:
        geom_kind[int(g)] = "circles"
    for g in threat_geom:
        geom_kind[int(g)] = "threats"
    for g in agent_geom:
        geom_kind[int(g)] = "agents"
    obstacle_geoms = np.flatnonzero(model.geom_group == OBSTACLE_GROUP).astype(np.int32)
    return SceneIndex(
        agent_names=names,
        agent_body=agent_body,
        agent_geom=agent_geom,
        agent_qpos=qpos,
        agent_qvel=qvel,
        agent_ctrl=ctrl,
        circle_mocap=np.array([model.body_mocapid[b] for b in circle_body], dtype=np.int32),
        circle_geom=circle_geom,
        threat_mocap=np.array([model.body_mocapid[b] for b in threat_body], dtype=np.int32),
        threat_geom=threat_geom,
        obstacle_geoms=obstacle_geoms,
        geom_kind=geom_kind,
    )


def unnamed_elements(model: mujoco.MjModel) -> list[str]:
    """Elements without a name (the world body excepted); should be empty."""
    obj = mujoco.mjtObj
    counts = {
        obj.mjOBJ_BODY: model.nbody, obj.mjOBJ_JOINT: model.njnt, obj.mjOBJ_GEOM: model.ngeom,
        obj.mjOBJ_SITE: model.nsite, obj.mjOBJ_CAMERA: model.ncam,
        obj.mjOBJ_ACTUATOR: model.nu, obj.mjOBJ_SENSOR: model.nsensor,
        obj.mjOBJ_LIGHT: model.nlight, obj.mjOBJ_MATERIAL: model.nmat,
        obj.mjOBJ_TEXTURE: model.ntex, obj.mjOBJ_MESH: model.nmesh,
    }
    out = []
    for kind, n in counts.items():
        for i in range(n):
            if kind == obj.mjOBJ_BODY and i == 0:
                continue
            if not mujoco.mj_id2name(model, kind, i):
                out.append(f"{kind.name}[{i}]")
    return out


#: MJCF attributes that hold an element's name or a reference to one (renamed together)
_NAME_ATTRIBUTES = frozenset({
    "name", "class", "childclass", "joint", "jointinparent", "site", "body", "body1", "body2",
    "geom", "geom1", "geom2", "target", "objname", "refname", "tendon", "actuator", "camera",
    "material", "texture", "mesh", "hfield", "cranksite", "slidersite",
})

#: geom fields an env may tune on its compiled model (``_configure_model``), copied into
#: the export by geom name: MjModel field -> MjsGeom attribute
_GEOM_CONTACT_FIELDS = {"geom_solref": "solref", "geom_solimp": "solimp",
                        "geom_priority": "priority", "geom_friction": "friction",
                        "geom_margin": "margin", "geom_gap": "gap"}


def scene_xml(scene: Scene, agent: AgentSpec | None = None, *,
              model: mujoco.MjModel | None = None, timestep: float | None = None,
              integrator: str = "implicitfast", separator: str = "-") -> str:
    """The scene as one MJCF document that MuJoCo and ``dm_control.mjcf`` both parse.

    ``model`` is a compiled model of the scene (an env's ``env.model``): the document
    then carries its ``option.timestep`` and integrator, and the per-geom contact
    parameters (``solref``, ``solimp``, ``priority``, ``friction``, ``margin``,
    ``gap``) the env set after compiling, so the parsed model steps as the env's does.
    Without ``model``, ``timestep`` (s) must be given, the physics step of the model
    the document is for (an env's ``model.opt.timestep``: ``timestep``, not the
    control period ``timestep * frame_skip``).

    dm_control's ``mjcf`` reserves ``/`` for the scopes of attached models and
    refuses identifiers containing it (``mjcf.attribute.Identifier``), and has no
    ``<frame>`` element (its schema, ``dm_control/mjcf/schema.xml``). The document
    therefore writes each ``/`` of an element or class name (``agent_0/slide_x``,
    ``agent_0/agent``) as ``separator`` (``agent_0-slide_x``) and places each robot
    body at its frame's position (the builder's frames carry only a position).
    ``separator="/"`` keeps the model's own names, for MuJoCo alone.
    """
    if model is not None:
        if timestep is not None:
            raise ValueError("scene_xml: give model= or timestep=, not both (the model's "
                             "option.timestep is the document's)")
        timestep = float(model.opt.timestep)
        names = {v: k for k, v in INTEGRATORS.items()}
        integrator = names[mujoco.mjtIntegrator(int(model.opt.integrator))]
    elif timestep is None:
        raise ValueError("scene_xml needs the physics step of the model it writes: pass "
                         "model= (e.g. env.model) or timestep= (env.model.opt.timestep)")
    if not isinstance(separator, str) or not separator or any(
            c in separator for c in ' "<>&'):
        raise ValueError(f"separator must be a non-empty string without spaces, quotes, "
                         f"'<', '>' or '&', got {separator!r}")
    spec = build_spec(scene, agent, timestep=timestep, integrator=integrator)
    if model is not None:
        _copy_geom_contacts(spec, model)
    spec.compile()
    return _portable_mjcf(spec.to_xml(), separator)


def _copy_geom_contacts(spec: mujoco.MjSpec, model: mujoco.MjModel) -> None:
    for geom in spec.geoms:
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, geom.name)
        if gid < 0:
            raise ValueError(f"scene_xml: model has no geom named {geom.name!r}; "
                             f"is it a model of this scene?")
        for field_name, attr in _GEOM_CONTACT_FIELDS.items():
            value = getattr(model, field_name)[gid]
            setattr(geom, attr, value.tolist() if np.ndim(value) else value.item())


def _portable_mjcf(xml: str, separator: str) -> str:
    """``xml`` without ``<frame>`` elements and with ``/`` in names as ``separator``."""
    import xml.etree.ElementTree as ET

    root = ET.fromstring(xml)
    for parent in list(root.iter()):
        for child in list(parent):
            if child.tag != "frame":
                continue
            extra = set(child.attrib) - {"pos"}
            if extra or any(c.tag != "body" for c in child):
                raise ValueError(f"scene_xml: a <frame> with {sorted(extra)} or non-body "
                                 f"children cannot be flattened")
            offset = np.array([float(v) for v in child.get("pos", "0 0 0").split()])
            k = list(parent).index(child)
            parent.remove(child)
            for j, body in enumerate(list(child)):
                pos = np.array([float(v) for v in body.get("pos", "0 0 0").split()])
                body.set("pos", " ".join(f"{v:.12g}" for v in pos + offset))
                parent.insert(k + j, body)
    if separator != "/":
        for element in root.iter():
            for key, value in element.attrib.items():
                if key in _NAME_ATTRIBUTES and "/" in value:
                    element.set(key, value.replace("/", separator))
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="unicode") + "\n"
