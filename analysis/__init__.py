"""The paper's tables, claims and figures from run directories, replicate's or a swarm's.

`report` is ``python -m experiments report DIR``: Table 1 beside the paper's (`data/`), the
paper's claims with rank tests, what the runs say about the model, Fig. 3 (`figures`). The
numbers themselves come from `observer.summary`, the one function both shells use.
"""
