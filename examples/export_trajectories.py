"""Robot trajectories for pedestrian-dynamics tools: JuPedSim SQLite, read by PedPy.

Two episodes of the physical evacuation (simple room, two robots following the shortest
safe path: the ``evac_guide`` controller) are written as ``runs/traj/episode_<seed>.sqlite``
(robot positions per frame at fps = 1 / dt and the walkable area), which is what
``mjrescue export-trajectories evacuation-ppo --controller evac_guide --episodes 2
--out runs/traj`` does. PedPy then computes each robot's speed and the density in a
measurement area in front of the exit.

    python examples/export_trajectories.py          # two episodes, seconds
"""

from pathlib import Path

import pedpy

from mjrescue.train.evaluation import export_trajectories

out = Path("runs/traj")
paths = export_trajectories("evacuation-ppo", out, controller="evac_guide", episodes=2,
                            force=True)  # force: overwrite an earlier export in runs/traj
for path in paths:
    traj = pedpy.load_trajectory_from_jupedsim_sqlite(trajectory_file=path)
    area = pedpy.load_walkable_area_from_jupedsim_sqlite(trajectory_file=path)
    speed = pedpy.compute_individual_speed(traj_data=traj, frame_step=5)
    x0, y0, x1, y1 = area.bounds
    front = pedpy.MeasurementArea([(x1 - 3, y1 - 3), (x1, y1 - 3), (x1, y1), (x1 - 3, y1)])
    density = pedpy.compute_classic_density(traj_data=traj, measurement_area=front)
    print(f"{path}: {traj.data['id'].nunique()} robots, {traj.data['frame'].max() + 1} frames "
          f"at {traj.frame_rate:g} fps; mean speed {speed['speed'].mean():.2f} m/s; "
          f"peak density in the 3 x 3 m before the exit {density['density'].max():.2f} /m^2")
