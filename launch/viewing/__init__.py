"""Viewing a run. The 3D view in Rerun (the optional `viz` extra; `launch/viz.py` live, `launch/replay.py
RUN/run.mcap --viz` from a recording): scene.py, swarm_viz.py, rerun_stream.py, live.py, recorded.py,
geometry.py, saliency.py, options.py; attach.py holds the Zenoh flags of the processes that only watch.
Recorded runs for other people's viewers: a run's `run.mcap` (msgpack, our own schemas) converted into
a file a robotics viewer opens by itself. foxglove_mcap.py writes Foxglove's schemas (the optional
`foxglove` extra); `launch/replay.py RUN --foxglove OUT.mcap` is its command line."""
