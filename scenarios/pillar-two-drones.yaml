# The paper's saliency scene (Fig. "saliency map in a scenario with two drones"): two drones whose
# straight lines cross at a pillar, so each senses the pillar and the other drone on the way to its
# goal. The forest's limits and sensing, so the forest-d10-n8 models fly it. launch/saliency_pillar.py.
version: 1
name: pillar-two-drones
seed: 0
dynamics: kinematic
limits: {v_max: [3.5, 3.5, 3.5], a_max: [20.0, 20.0, 9.6], radius: 0.15, horizon: 1.0}
sensing: {range: 4.0, rate_hz: 15, max_points: 1500}
timeout_s: 20
world: {generator: none}
obstacles:
  - {shape: cylinder, center: [0.0, 0.0, 2.0], radius: 0.4, half_length: 3.0}
agents:
  placement: explicit
  explicit:
    - {start: [-6.0, -1.2, 2.0], goal: [6.0, 1.2, 2.0]}
    - {start: [-6.0, 1.2, 2.0], goal: [6.0, -1.2, 2.0]}
