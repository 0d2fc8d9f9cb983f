# The recipe for a forest-d10-n8 model: `python launch/reproduce.py models/forest-d10-n8.recipe.yaml`
# (resumable: run it again after an interruption). Everything it writes stays under data/ (ignored by
# git); a model is shipped by copying it to models/forest-d10-n8.pt only once it passes the bar of
# models/README.md, because swarm.py flies that file by default. Today's result: models/README.md.
name: forest-d10-n8
scenario: scenarios/forest-d10-n8.yaml
work: data/recipes/forest-d10-n8
output: data/models/forest-d10-n8.pt
stages:
  # Round 0: the expert (guidance from what the drone senses) flies 24 missions.
  - collect: {seeds: 100-123, out: r0, guidance: sensed, random: 35, workers: 2}
  # Behavioural cloning; the checkpoint is chosen on closed-loop flights of 4 held-back seeds.
  - train:
      data: [r0]
      out: r0.pt
      epochs: 30
      qp_after: 30
      lr_schedule: cosine
      point_encoder: pointnet_maxpool
      q_residual: true
      q_scale: 2.0
      eval_seeds: 200-203
      eval_every: 5
      eval_workers: 2
      threads: 2
  # DAgger round 1: the round-0 learner flies, the expert labels and takes over within 0.3 m.
  - collect: {seeds: 300-303, out: r1, dagger: r0.pt, round: 1, takeover_margin: 0.3, workers: 2}
  # Retrain from scratch on both rounds, the network blind to acceleration and attitude (they let a
  # cloned policy copy the expert's manoeuvre instead of reading the scan: docs/NOTES.md).
  - train:
      data: [r0, r1]
      out: r1.pt
      epochs: 8
      qp_after: 8
      lr_schedule: cosine
      point_encoder: pointnet_maxpool
      q_residual: true
      q_scale: 2.0
      no_acceleration_input: true
      eval_seeds: 200-203
      eval_every: 2
      eval_workers: 2
      threads: 2
  # DAgger round 2: the acceleration-blind learner flies; missions cut at 30 s (450 ticks).
  - collect: {seeds: 304-307, out: r2, dagger: r1.pt, round: 2, takeover_margin: 0.3, workers: 2, max_ticks: 450}
  - train:
      data: [r0, r1, r2]
      init: r1.pt
      out: r2.pt
      epochs: 4
      qp_after: 4
      lr: 0.0003
      lr_schedule: cosine
      point_encoder: pointnet_maxpool
      q_residual: true
      q_scale: 2.0
      no_acceleration_input: true
      eval_seeds: 200-203
      eval_every: 2
      eval_workers: 2
      threads: 2
