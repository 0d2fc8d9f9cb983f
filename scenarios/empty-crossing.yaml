# No obstacles; 4 drones in lanes 2 m apart, two flying +x and two -x. The straight paths never come
# within 2 m of each other, so a planner that flies straight at any speed succeeds: a smoke test of
# the whole loop (scan -> plan -> commit -> track -> goal).
version: 1
name: empty-crossing
seed: 0
dynamics: kinematic
limits: {v_max: [3.5, 3.5, 3.5], a_max: [20.0, 20.0, 9.6], radius: 0.15, horizon: 1.0}
sensing: {range: 4.0, rate_hz: 15, max_points: 1500}
timeout_s: 30
world: {generator: none}
agents:
  placement: explicit
  explicit:
    - {start: [-5.0, -3.0, 2.0], goal: [5.0, -3.0, 2.0]}
    - {start: [5.0, -1.0, 2.0], goal: [-5.0, -1.0, 2.0]}
    - {start: [-5.0, 1.0, 2.0], goal: [5.0, 1.0, 2.0]}
    - {start: [5.0, 3.0, 2.0], goal: [-5.0, 3.0, 2.0]}
