# Paper, EXPERIMENTS: the corridor, 8 m wide and 20 m long (4 m tall here: the paper gives no height),
# with vertical and horizontal pillars and dynamic obstacles; drones fly end to end, every other one
# the opposite way. Closed on all six sides (end walls 1 m behind the start and goal faces): the only
# way to a goal is through the passage. Starts and goals keep 1 m from every surface and 0.6 m from
# each other. Kinematic quadrotor limits.
version: 1
name: corridor-d10-n8
seed: 0
dynamics: kinematic
limits: {v_max: [3.5, 3.5, 3.5], a_max: [20.0, 20.0, 9.6], radius: 0.15, horizon: 1.0}
sensing: {range: 4.0, rate_hz: 15, max_points: 1500}
timeout_s: 60
world:
  generator: corridor
  length: 20.0
  width: 8.0
  height: 4.0
  density: 0.10
  dynamic_fraction: 0.5
  obstacle_speed: 2.0
agents:
  count: 8
  placement: corridor_ends
  min_separation: 0.6  # between any two starts or goals (25 drones fit on a face)
