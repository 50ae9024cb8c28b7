"""Physics and sensing checks against closed-form answers."""

import math
import re

import mujoco
import numpy as np
import pytest

from mjrescue.envs.sensing import RaySensor, power_from_distance
from mjrescue.models.builder import AgentSpec, build_scene, unnamed_elements
from mjrescue.models.scene import AgentStart, Arena, CircleObstacle, Scene


def _one_agent_scene(**kw):
    return Scene("probe", Arena(50, 50, border_walls=False), agents=(AgentStart("agent_0", 1, 25),),
                 **kw)


@pytest.mark.parametrize("u", [1.0, 0.5])
@pytest.mark.parametrize("spec", [AgentSpec(), AgentSpec(mass=2.0, damping=1.5, gear=0.8)])
def test_terminal_speed_matches_damping_formula(spec, u):
    model, idx = build_scene(_one_agent_scene(), spec)
    data = mujoco.MjData(model)
    data.ctrl[idx.agent_ctrl[0, 0]] = u
    tau = spec.mass / spec.damping
    for _ in range(int(12 * tau / model.opt.timestep)):
        mujoco.mj_step(model, data)
    v = data.qvel[idx.agent_qvel[0, 0]]
    expected = spec.gear * u / spec.damping
    assert abs(v - expected) / expected < 0.02
    # the study's per-step factor: beta = exp(-c dt / m)
    v0 = data.qvel[idx.agent_qvel[0, 0]]
    data.ctrl[:] = 0
    steps = 10
    for _ in range(steps):
        mujoco.mj_step(model, data)
    beta = math.exp(-spec.damping * steps * model.opt.timestep / spec.mass)
    assert abs(data.qvel[idx.agent_qvel[0, 0]] - beta * v0) / (beta * v0) < 0.02


def test_qpos_is_world_position():
    model, idx = build_scene(_one_agent_scene())
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.qpos[idx.agent_qpos[0]], [1, 25])
    np.testing.assert_allclose(data.xpos[idx.agent_body[0], :2], [1, 25])


@pytest.mark.parametrize("cx,cy,ray", [(2.0, 25.0, 0), (1.5, 25.5, 1), (1.0, 24.2, 6)])
def test_ray_power_matches_cylinder_distance(cx, cy, ray):
    r_obs, spec, rng = 0.3, AgentSpec(), 1.0
    scene = _one_agent_scene(circles=(CircleObstacle("obstacle_0", cx, cy, r_obs),))
    model, idx = build_scene(scene, spec)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    sensor = RaySensor(model, idx.agent_body, spec.ray_directions(), spec.radius, rng)
    power = sensor.sense(data)
    # the ray passes through the cylinder's centre: hit at centre distance - radius
    d_centre = math.hypot(cx - 1.0, cy - 25.0)
    gap = d_centre - r_obs - spec.radius
    assert abs(power[0, ray, 1] - (1.0 - gap / rng)) < 1e-6
    assert abs(sensor.dist[0, ray, 1] - (d_centre - r_obs)) < 1e-6
    assert np.all(power[0, :, 0] == 0.0)  # no neighbour in sight
    others = [k for k in range(spec.n_rays) if k != ray]
    assert np.all(power[0, others, 1] <= power[0, ray, 1])


def test_ray_separates_neighbours_from_obstacles():
    spec = AgentSpec()
    scene = Scene("pair", Arena(10, 10), agents=(AgentStart("agent_0", 5, 5),
                                                AgentStart("agent_1", 5.5, 5)))
    model, idx = build_scene(scene, spec)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    sensor = RaySensor(model, idx.agent_body, spec.ray_directions(), spec.radius, 1.0)
    p = sensor.sense(data)
    gap = 0.5 - 2 * spec.radius
    assert abs(p[0, 0, 0] - (1 - gap)) < 1e-6  # agent_1 seen by ray 0 as a neighbour
    assert p[0, 0, 1] == 0.0  # walls are 5 m away: out of range
    assert abs(p[1, 4, 0] - (1 - gap)) < 1e-6  # and agent_0 by agent_1's ray 4
    assert unnamed_elements(model) == []


def test_power_mapping_edges():
    p = power_from_distance(np.array([-1.0, 0.05, 0.55, 1.05, 3.0]), 0.05, 1.0)
    np.testing.assert_allclose(p, [0.0, 1.0, 0.5, 0.0, 0.0])


def test_mocap_obstacles_move_without_recompile():
    scene = _one_agent_scene(circles=(CircleObstacle("obstacle_0", 2.0, 25.0, 0.3),))
    spec = AgentSpec()
    model, idx = build_scene(scene, spec)
    data = mujoco.MjData(model)
    data.mocap_pos[idx.circle_mocap[0], :2] = [1.0, 26.0]
    mujoco.mj_forward(model, data)
    sensor = RaySensor(model, idx.agent_body, spec.ray_directions(), spec.radius, 1.0)
    p = sensor.sense(data)
    assert abs(sensor.dist[0, 2, 1] - 0.7) < 1e-6  # now straight up (ray 2)
    assert p[0, 0, 1] == 0.0


def _physical_envs():
    from mjrescue.envs import evacuation_v0, formation_v0

    return {"formation": formation_v0.parallel_env, "evacuation": evacuation_v0.parallel_env}


@pytest.mark.parametrize("task", ["formation", "evacuation"])
def test_scene_xml_is_the_model_the_env_steps_in_dm_control(task):
    """dm_control's ``mjcf`` parses the export, ``mjcf.Physics`` compiles it, and the
    compiled model has the env's physics step (0.1 s for the formation, whose env
    step is one Euler step; 0.01 s for the evacuation, 10 per env step), integrator,
    elements and contact parameters; pushed into the walls, it follows the env's
    model."""
    from dm_control import mjcf

    env = _physical_envs()[task]()
    root = mjcf.from_xml_string(env.scene_xml())
    ours = mjcf.Physics.from_mjcf_model(root).model.ptr
    m = env.model
    assert ours.opt.timestep == m.opt.timestep == env.timestep
    assert ours.opt.integrator == m.opt.integrator
    assert (ours.nbody, ours.ngeom, ours.njnt, ours.nu, ours.nsite, ours.ncam) == \
        (m.nbody, m.ngeom, m.njnt, m.nu, m.nsite, m.ncam)
    assert unnamed_elements(ours) == []
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(m.ngeom)]
    gid = [mujoco.mj_name2id(ours, mujoco.mjtObj.mjOBJ_GEOM, n.replace("/", "-"))
           for n in names]
    assert min(gid) >= 0
    np.testing.assert_allclose(ours.geom_solref[gid], m.geom_solref, rtol=1e-5)
    np.testing.assert_allclose(ours.geom_solimp[gid], m.geom_solimp, rtol=1e-5)
    np.testing.assert_array_equal(ours.geom_priority[gid], m.geom_priority)
    np.testing.assert_allclose(ours.geom_size[gid], m.geom_size, rtol=1e-5)
    bid = [mujoco.mj_name2id(ours, mujoco.mjtObj.mjOBJ_BODY,
                             mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b).replace("/", "-"))
           for b in range(1, m.nbody)]
    np.testing.assert_allclose(ours.body_pos[bid], m.body_pos[1:], atol=1e-6)
    # every robot driven into the south-west walls for 12 s: contacts included, the two
    # models move the robots alike
    theirs_data, ours_data = mujoco.MjData(m), mujoco.MjData(ours)
    theirs_data.ctrl[:] = ours_data.ctrl[:] = -1.0
    steps = int(round(12.0 / m.opt.timestep))
    mujoco.mj_step(m, theirs_data, steps)
    mujoco.mj_step(ours, ours_data, steps)
    radius = env.agent_spec.radius
    # at the walls, or against a robot there (every robot started over 1.4 m out)
    assert theirs_data.qpos.min() < 2 * radius and theirs_data.qpos.max() < 6 * radius
    np.testing.assert_allclose(ours_data.qpos, theirs_data.qpos, atol=1e-4)


def test_scene_xml_keeps_the_models_names_with_a_slash_separator():
    from dm_control import mujoco as dm_mujoco

    from mjrescue.envs import formation_v0
    from mjrescue.models.builder import scene_xml

    env = formation_v0.parallel_env()
    xml = env.scene_xml(separator="/")
    # the slash is MuJoCo's own scoping (and dm_control's mjcf attachments'), which
    # dm_control's Physics gives named access to
    physics = dm_mujoco.Physics.from_xml_string(xml)
    names = physics.named.data.xpos.axes.row.names
    assert "agent_0" in names and "obstacle_0" in names
    np.testing.assert_allclose(physics.named.data.xpos["agent_0"][:2],
                               [env.scene.agents[0].x, env.scene.agents[0].y])
    assert "agent_0/slide_x" in physics.named.data.qpos.axes.row.names
    m2 = mujoco.MjModel.from_xml_string(xml)
    assert m2.ngeom == env.model.ngeom and unnamed_elements(m2) == []
    portable = scene_xml(env.scene, env.agent_spec, timestep=0.1)
    assert re.search(r'(name|class)="[^"]*/', xml)
    assert not re.search(r'="[^"]*/[^"]*"', portable) and "<frame" not in portable


def test_scene_xml_wants_the_physics_step():
    from mjrescue.envs import formation_v0
    from mjrescue.models.builder import scene_xml

    env = formation_v0.parallel_env()
    with pytest.raises(ValueError, match="needs the physics step"):
        scene_xml(env.scene, env.agent_spec)
    with pytest.raises(ValueError, match="not both"):
        scene_xml(env.scene, env.agent_spec, model=env.model, timestep=0.1)
    with pytest.raises(ValueError, match="separator"):
        scene_xml(env.scene, env.agent_spec, timestep=0.1, separator="")
    m = mujoco.MjModel.from_xml_string(scene_xml(env.scene, env.agent_spec, timestep=0.05,
                                                 integrator="euler"))
    assert m.opt.timestep == 0.05 and m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER


def test_scene_rejects_a_start_inside_an_obstacle():
    from mjrescue.models.scene import BoxObstacle

    with pytest.raises(ValueError, match="agents start 'agent_0'.*obstacle_0"):
        _one_agent_scene(circles=(CircleObstacle("obstacle_0", 1.1, 25.0, 0.3),))
    with pytest.raises(ValueError, match="inside obstacle 'box_0'"):
        _one_agent_scene(boxes=(BoxObstacle("box_0", 1.0, 25.2, 0.5, 0.5, yaw=0.3),))
    with pytest.raises(ValueError, match="used by both"):
        Scene("dup", agents=(AgentStart("a", 1, 1), AgentStart("a", 2, 2)))
