# A fault experiment written down once: six drones in lanes 2 m apart (alternating direction, no
# obstacles: a drone that keeps flying reaches its goal, whatever the planner), flown under a delay,
# some loss, a partition, one hung agent and one killed agent. launch/swarm.py injects the faults:
# block (docs/faults.md); flags given as well take precedence (swarm.py --help, at the end).
#   python launch/swarm.py --scenario scenarios/faults-crossing.yaml --sim-time --tick-deadline 0.2
# (in sim time a lost scan or trajectory costs the world one tick deadline: 10 s by default).
version: 1
name: faults-crossing
seed: 0
dynamics: kinematic
limits: {v_max: [3.5, 3.5, 3.5], a_max: [20.0, 20.0, 9.6], radius: 0.15, horizon: 1.0}
sensing: {range: 4.0, rate_hz: 15, max_points: 1500}
timeout_s: 30
world: {generator: none}
agents:
  placement: explicit
  explicit:
    - {start: [-5.0, -5.0, 2.0], goal: [5.0, -5.0, 2.0]}
    - {start: [5.0, -3.0, 2.0], goal: [-5.0, -3.0, 2.0]}
    - {start: [-5.0, -1.0, 2.0], goal: [5.0, -1.0, 2.0]}
    - {start: [5.0, 1.0, 2.0], goal: [-5.0, 1.0, 2.0]}
    - {start: [-5.0, 3.0, 2.0], goal: [5.0, 3.0, 2.0]}
    - {start: [5.0, 5.0, 2.0], goal: [-5.0, 5.0, 2.0]}
faults:
  delay_ms: 20           # --delay-ms: every received message of `keys`, plus U(0, jitter_ms)
  jitter_ms: 5           # --jitter-ms
  loss: 0.02             # --loss (Bernoulli; or loss_burst: B for bursts, or gilbert_elliott: "P_BAD,P_GOOD")
  keys: [layer, traj, scan]  # --fault-keys
  seed: 7                # --fault-seed (default: the run's seed)
  partitions: ["0-2|3-5@1:1"]  # --partition: 0-2 and 3-5 hear nothing of each other from 1 s for 1 s
  stop: ["2@1.0:2"]      # --stop: SIGSTOP agent 2 at sim time 1 s, SIGCONT it 2 wall seconds later
  kill: ["4@1.5"]        # --kill: SIGKILL agent 4 at sim time 1.5 s
