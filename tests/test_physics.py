"""Physics and sensing checks against closed-form answers."""

import math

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


def test_scene_xml_loads_in_dm_control_with_named_access():
    from dm_control import mujoco as dm_mujoco

    from mjrescue.envs import formation_v0
    from mjrescue.models.builder import scene_xml

    env = formation_v0.parallel_env()
    xml = scene_xml(env.scene, env.agent_spec)
    # dm_control's Physics gives named access (its mjcf parser reserves '/' for
    # its own scoping, which our 'agent_0/range_3' names follow)
    physics = dm_mujoco.Physics.from_xml_string(xml)
    names = physics.named.data.xpos.axes.row.names
    assert "agent_0" in names and "obstacle_0" in names
    np.testing.assert_allclose(physics.named.data.xpos["agent_0"][:2],
                               [env.scene.agents[0].x, env.scene.agents[0].y])
    m2 = mujoco.MjModel.from_xml_string(xml)
    assert m2.ngeom == env.model.ngeom and unnamed_elements(m2) == []


def test_scene_rejects_a_start_inside_an_obstacle():
    from mjrescue.models.scene import BoxObstacle

    with pytest.raises(ValueError, match="agents start 'agent_0'.*obstacle_0"):
        _one_agent_scene(circles=(CircleObstacle("obstacle_0", 1.1, 25.0, 0.3),))
    with pytest.raises(ValueError, match="inside obstacle 'box_0'"):
        _one_agent_scene(boxes=(BoxObstacle("box_0", 1.0, 25.2, 0.5, 0.5, yaw=0.3),))
    with pytest.raises(ValueError, match="used by both"):
        Scene("dup", agents=(AgentStart("a", 1, 1), AgentStart("a", 2, 2)))
