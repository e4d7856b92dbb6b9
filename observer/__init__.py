"""What the experimenter sees: metrics, result files and Rerun recordings.

`metrics` computes the paper's patrolling p(l) and the goal metrics from visit data;
`results` writes and resumes ``evaluations.csv``; `recorder` logs to Rerun (the only module
that imports rerun); `node` is the Zenoh shell that subscribes to a run.
"""
