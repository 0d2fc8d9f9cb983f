# The corridor of corridor-d10-n8.yaml with Crazyflie 2 physics: v_max 1 m/s, a_max 2 m/s^2,
# horizon 3 s, obstacles at most 1 m/s, radius 0.1 m.
version: 1
name: corridor-d10-n8-crazyflie
seed: 0
dynamics: crazyflie
physics_dt: 0.002
limits: {v_max: [1.0, 1.0, 1.0], a_max: [2.0, 2.0, 2.0], radius: 0.1, horizon: 3.0}
sensing: {range: 4.0, rate_hz: 15, max_points: 1500}
timeout_s: 120
world:
  generator: corridor
  length: 20.0
  width: 8.0
  height: 4.0
  density: 0.10
  dynamic_fraction: 0.5
  obstacle_speed: 1.0
agents:
  count: 8
  placement: corridor_ends
  min_separation: 0.6  # between any two starts or goals (25 drones fit on a face)
  goal_tolerance: 0.2
