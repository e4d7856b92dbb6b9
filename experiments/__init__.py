"""The paper's experiment in one process, and the command line of the whole project.

`runner` steps many runs per tick with the same `WorldLoop` and agent cores as the networked
swarm; `replicate` is the paper's protocol (2 arenas x 4 fitnesses x 11 runs), resumable;
`config` composes every component's config; `provenance` records how a run directory was
made. ``python -m experiments`` (`__main__`) is the command line of every package: replicate,
report (`analysis`), swarm and secure (`operations`), bench (`benchmarks`).
"""
