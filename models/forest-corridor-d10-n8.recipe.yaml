# The recipe for a model trained on both of the paper's scenes, the forest and the closed corridor:
# `python launch/reproduce.py models/forest-corridor-d10-n8.recipe.yaml` (resumable). The pipeline of
# forest-d10-n8.recipe.yaml with the scan guide's narrow ladder throughout: the expert labels along the
# learner's scan guide with its memory (scan_memory) and its 0.3 m fallback (--guide-narrow), and the
# network's goal feature is that same guide (PolicyConfig.guide_narrow_m), so the model flies narrow
# passages by default. Half the missions are flown in the forest, half in the closed corridor; the
# checkpoints are checked on held-back corridor seeds. Not shipped: on the closed corridor's test seeds
# it flew worse than `direct` along the same guide (models/README.md, "Tried, not shipped").
name: forest-corridor-d10-n8
scenario: scenarios/corridor-d10-n8.yaml
work: data/recipes/forest-corridor-d10-n8
output: data/models/forest-corridor-d10-n8.pt
stages:
  - collect: {seeds: 400-407, out: c0, guidance: scan_memory, guide_narrow: [0.3], random: 35, workers: 2}
  - collect:
      {scenario: scenarios/forest-d10-n8.yaml, seeds: 400-407, out: f0, guidance: scan_memory, guide_narrow: [0.3],
       random: 35, workers: 2}
  - train:
      data: [c0, f0]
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
      guide_narrow: [0.3]
      eval_seeds: 200-203
      eval_every: 2
      eval_workers: 2
      eval_corridor: 0.3
      eval_corridor_share: 0.5
      threads: 2
  - train:
      data: [c0, f0]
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
      guide_narrow: [0.3]
      eval_seeds: 200-203
      eval_every: 2
      eval_workers: 2
      eval_corridor: 0.3
      eval_corridor_share: 0.5
      threads: 2
