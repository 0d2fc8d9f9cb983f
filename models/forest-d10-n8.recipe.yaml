# The recipe for a forest-d10-n8 model: `python launch/reproduce.py models/forest-d10-n8.recipe.yaml`
# (resumable: run it again after an interruption). Everything it writes stays under data/ (ignored by
# git); a model is shipped by copying it to models/forest-d10-n8.pt only once it passes the bar of
# models/README.md, because swarm.py flies that file by default. Today's result: models/README.md.
# The fourth session's pipeline: the learner flies inside its scan corridor (agent/corridor.py) in the
# closed-loop checks and in DAgger, so its rollouts survive to the states where it gets stuck.
name: forest-d10-n8
scenario: scenarios/forest-d10-n8.yaml
work: data/recipes/forest-d10-n8
output: data/models/forest-d10-n8.pt
stages:
  # Round 0: the expert (guidance from what the drone senses) flies 24 missions.
  - collect: {seeds: 100-123, out: r0, guidance: sensed, random: 35, workers: 2}
  # Behavioural cloning, the network blind to acceleration and attitude (they let a cloned policy copy
  # the expert's manoeuvre instead of reading the scan: docs/NOTES.md); checkpoints chosen on flights
  # of 4 held-back seeds inside the corridor.
  - train:
      data: [r0]
      out: r0.pt
      epochs: 10
      qp_after: 10
      lr_schedule: cosine
      point_encoder: pointnet_maxpool
      q_residual: true
      q_scale: 2.0
      no_acceleration_input: true
      eval_seeds: 200-203
      eval_every: 5
      eval_workers: 2
      eval_corridor: 0.3
      threads: 2
  # DAgger round 1: the round-0 learner flies inside its corridor; the expert labels every state and
  # takes over within 0.2 m; missions cut at 30 s (450 ticks).
  - collect: {seeds: 300-305, out: c1, dagger: r0.pt, round: 1, takeover_margin: 0.2, corridor: 0.3, workers: 2, max_ticks: 450}
  - train:
      data: [r0, c1]
      init: r0.pt
      out: c1.pt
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
      eval_corridor: 0.3
      threads: 2
  # DAgger round 2: the fine-tuned learner flies.
  - collect: {seeds: 308-311, out: c2, dagger: c1.pt, round: 2, takeover_margin: 0.2, corridor: 0.3, workers: 2, max_ticks: 450}
  - train:
      data: [r0, c1, c2]
      init: c1.pt
      out: c2.pt
      epochs: 2
      qp_after: 2
      lr: 0.0003
      lr_schedule: cosine
      point_encoder: pointnet_maxpool
      q_residual: true
      q_scale: 2.0
      no_acceleration_input: true
      eval_seeds: 200-203
      eval_every: 2
      eval_workers: 2
      eval_corridor: 0.3
      threads: 2
