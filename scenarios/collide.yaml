# Two drones head-on on the same line, no obstacles: a planner that flies straight at its goal
# collides in the middle (both at the same speed meet at x = 0). A planner that avoids drones must
# swerve. Used to test collision detection end to end.
version: 1
name: collide
seed: 0
dynamics: kinematic
limits: {v_max: [3.5, 3.5, 3.5], a_max: [20.0, 20.0, 9.6], radius: 0.15, horizon: 1.0}
sensing: {range: 4.0, rate_hz: 15, max_points: 1500}
timeout_s: 20
world: {generator: none}
agents:
  placement: explicit
  explicit:
    - {start: [-5.0, 0.0, 2.0], goal: [5.0, 0.0, 2.0]}
    - {start: [5.0, 0.0, 2.0], goal: [-5.0, 0.0, 2.0]}
