"""Operating a swarm: the launcher (host roles, supervision, restarts, the run directory),
the secured deployment's files, and the one way processes are started and stopped.

`launch` is ``python -m experiments swarm`` (``deploy/launch_swarm.sh``); `secure` writes a
TLS + password + access-control deployment (``python -m experiments secure``); `processes`
starts a child so that it dies with its parent and stops it by pid.
"""
