"""Every benchmark of the project, run through one entry point, `launch/bench.py` (docs/benchmarks.md).

The sections of `launch/bench.py [--only SECTION]` (sections.py): projection.py (ProxQP, tuned ProxQP,
DAQP, OSQP),
comms.py (codec, one-way latency; the raw-Zenoh end is comms/latency.py's), world.py (LiDAR, step rate,
Crazyflie tracking), expert.py (replan time), plan.py (the shipped model's plan in process, and a
recorded flight replayed plan by plan), policy.py (one learned plan, FLOPs, memory).

Its sub-commands, each a module with a main(argv): realtime.py (`launch/bench.py realtime`: an option's
cost in the real-time swarm), faults.py (`faults`), hosts.py (`hosts`), lease.py (`lease`),
projection_replay.py (`projection-replay`), scan_guide.py (`scan-guide`).

launch/ is the top floor: these modules may import agent/, world/ and comms/, never the other way.
"""
