# The scenario `launch/swarm.py --n 16` flies by default: the paper's forest at a modest 5% density
# (half dynamic), so that 16 drones crossing the sphere's centre is a meaningful but not hopeless
# mission. The agent count is overridden by --n.
version: 1
name: default
seed: 0
dynamics: kinematic
limits: {v_max: [3.5, 3.5, 3.5], a_max: [20.0, 20.0, 9.6], radius: 0.15, horizon: 1.0}
sensing: {range: 4.0, rate_hz: 15, max_points: 1500}
timeout_s: 60
world:
  generator: forest
  radius: 10.0
  density: 0.05
  dynamic_fraction: 0.5
  obstacle_speed: 2.0
agents:
  count: 16
  placement: antipodal_sphere
