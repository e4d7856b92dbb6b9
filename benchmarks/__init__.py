"""Benchmarks: robot-steps per second of each layer, in process and over Zenoh.

`bench` is ``python -m experiments bench`` (the world, the agent core, the in-process
pipeline, the recording); `swarm` runs lockstep swarms of real processes beside the bare
Zenoh ceiling (null processes that compute nothing), and the soak.
"""
