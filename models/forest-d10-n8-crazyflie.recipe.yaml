# The recipe for the Crazyflie model: `python launch/reproduce.py models/forest-d10-n8-crazyflie.recipe.yaml`
# (resumable: run it again after an interruption). The pipeline of models/forest-d10-n8.recipe.yaml (its
# comments say why each option is there) on the Crazyflie setting: the expert flies
# scenarios/forest-d10-n8-crazyflie.yaml (MuJoCo Crazyflie physics, Lee controller, v_max 1 m/s, a_max
# 2 m/s^2, horizon 3 s), so the network is built for those limits (launch/train.py reads them from the
# data) and its closed-loop checks fly the same physics. 10 missions instead of 16: a Crazyflie mission is
# about 4x as many ticks (1 m/s instead of 3.5), so 10 give about 2.7 times the kinematic data set's
# samples; hence 4 epochs instead of 6 (about twice the kinematic recipe's gradient steps).
# no_constraint: no collision branch and no learned row in the QP (the paper's "w/o opt"). With them, the
# branch learned nothing on this data (its loss stayed at ln 2) and its row held the drones back: 0/5 test
# missions, 22/40 drones; the same network flown without the row 5/5 (models/forest-d10-n8-crazyflie.md).
name: forest-d10-n8-crazyflie
scenario: scenarios/forest-d10-n8-crazyflie.yaml
work: data/recipes/forest-d10-n8-crazyflie
output: data/models/forest-d10-n8-crazyflie.pt
stages:
  - collect: {seeds: 400-409, out: g0, guidance: scan_memory, random: 35, workers: 2}
  - train:
      data: [g0]
      out: g0.pt
      epochs: 4
      qp_after: 4
      lr: 0.001
      lr_schedule: cosine
      point_encoder: pointnet_maxpool
      q_residual: true
      q_base: goal
      q_scale: 2.0
      no_acceleration_input: true
      no_constraint: true
      goal_source: scan_memory
      eval_seeds: 200-203
      eval_every: 2
      eval_workers: 2
      eval_corridor: 0.3
      eval_corridor_share: 0.5
      threads: 2
  - train:
      data: [g0]
      init: g0.pt
      out: g0f.pt
      epochs: 2
      qp_after: 2
      lr: 0.0003
      lr_schedule: cosine
      point_encoder: pointnet_maxpool
      q_residual: true
      q_base: goal
      q_goal_fade_m: 1.0
      q_scale: 2.0
      no_acceleration_input: true
      no_constraint: true
      goal_source: scan_memory
      eval_seeds: 200-203
      eval_every: 2
      eval_workers: 2
      eval_corridor: 0.3
      eval_corridor_share: 0.5
      threads: 2
