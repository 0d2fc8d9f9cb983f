# Paper, TRAINING: the forest used for the data set. 10% obstacle density (world/README.md defines it)
# in a sphere of radius 10 m, obstacles half static and half dynamic (trefoil knots 1 m wide, at most
# 2 m/s), 8 drones on the sphere flying to the antipodes. Kinematic quadrotor limits (EXPERIMENTS).
version: 1
name: forest-d10-n8
seed: 0
dynamics: kinematic
limits: {v_max: [3.5, 3.5, 3.5], a_max: [20.0, 20.0, 9.6], radius: 0.15, horizon: 1.0}
sensing: {range: 4.0, rate_hz: 15, max_points: 1500}
timeout_s: 60
world:
  generator: forest
  radius: 10.0
  density: 0.10
  dynamic_fraction: 0.5
  obstacle_speed: 2.0
  trefoil_width: 1.0
agents:
  count: 8
  placement: antipodal_sphere
