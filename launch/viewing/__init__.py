"""Recorded runs for other people's viewers: a run's `run.mcap` (msgpack, our own schemas) converted into
a file a robotics viewer opens by itself. foxglove_mcap.py writes Foxglove's schemas (the optional
`foxglove` extra); `launch/replay.py RUN --foxglove OUT.mcap` is its command line."""
