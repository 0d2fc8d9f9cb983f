# The recipe for a forest-d10-n8 model: `python launch/reproduce.py models/forest-d10-n8.recipe.yaml`
# (resumable: run it again after an interruption). Everything it writes stays under data/ (ignored by
# git); a model is shipped by copying it to models/forest-d10-n8.pt only once it passes the bar of
# models/README.md, because swarm.py flies that file by default. Today's result: models/README.md.
# The pipeline: the expert follows the learner's own scan guide (ScanGuide.aim, the
# guide's direction at the full reach) with the guide's point memory (goal source scan_memory: the
# returns of the last 3 s count too), so its labels agree with the network's goal feature; the
# network's output is a residual on `direct`'s ramp to that feature; the learner flies inside its scan
# corridor (0.3 m, share 0.5) in the checks; near its goal the residual fades out. An earlier
# memoryless pipeline (goal_source scan_guide) is in this file's git history.
name: forest-d10-n8
scenario: scenarios/forest-d10-n8.yaml
work: data/recipes/forest-d10-n8-memory
output: data/models/forest-d10-n8.pt
stages:
  # Round 0: the expert, aimed along the scan guide with its memory, flies 16 missions.
  - collect: {seeds: 400-415, out: g0, guidance: scan_memory, random: 35, workers: 2}
  # Behavioural cloning, the network blind to acceleration and attitude; checkpoints chosen on flights
  # of 4 held-back seeds inside the corridor.
  - train:
      data: [g0]
      out: g0.pt
      epochs: 6
      qp_after: 6
      lr: 0.001
      lr_schedule: cosine
      point_encoder: pointnet_maxpool
      q_residual: true
      q_base: goal
      q_scale: 2.0
      no_acceleration_input: true
      goal_source: scan_memory
      eval_seeds: 200-203
      eval_every: 2
      eval_workers: 2
      eval_corridor: 0.3
      eval_corridor_share: 0.5
      threads: 2
  # Fine-tuning with the residual faded within 1 m of the goal (PolicyConfig.q_goal_fade_m): round 0's
  # drones hovered just short of their goals (2026-12-16, commit 681bf6c). A DAgger round
  # on round 0 (6 missions cut at 30 s, 3 epochs) was tried there before the fade and did not help.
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
      goal_source: scan_memory
      eval_seeds: 200-203
      eval_every: 2
      eval_workers: 2
      eval_corridor: 0.3
      eval_corridor_share: 0.5
      threads: 2
