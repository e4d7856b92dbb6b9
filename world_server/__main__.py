from swarm_protocol.node import exit_now
from world_server.node import main

exit_now(main())  # without the interpreter's finalization (exit_now says why)
