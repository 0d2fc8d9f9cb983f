"""A swarm run as a library: launch/swarm.py parses the flags, `config.config_from_args` resolves and
validates them once into a `RunConfig`, and `run.run` flies it (router, recorder, world, agents,
supervision, the result). config: the run's configuration; faults: the scenario's and the flags' faults
merged; remote: agents on other hosts; supervise: the loop that follows the run and injects the process
faults; results: result.json and the recording's metadata; summary: the live line and the closing lines.
"""
