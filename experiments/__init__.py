"""The paper's experiment in one process, its report, the swarm launcher and the benchmarks.

`runner` steps many runs per tick with the same `World` and agent cores as the networked
swarm; `replicate` is the paper's protocol (2 arenas x 4 fitnesses x 11 runs), resumable;
`report` writes Table 1 beside the paper's, the claims with rank tests, and Fig. 3; `bench`
measures robot-steps/s.
"""
