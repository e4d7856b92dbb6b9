"""The wire contract every curiosity-swarm process shares.

`keys` builds every Zenoh key expression, `messages` defines the typed messages and their
msgpack codec, `config` loads frozen typed configs from TOML (unknown keys are errors), and
`robot` fixes the robot body whose units the sense and act messages use. Nothing here imports
zenoh except `node`, the one place where sessions are opened.
"""

# 2: a Sense's and an Act's numbers in one buffer each; 3: what recordings show (rays in the
# snapshots, paths in recorded traces, the sms of recorded evaluations)
PROTOCOL_VERSION = 3
