from robot_agent.node import main
from swarm_protocol.node import exit_now

exit_now(main())  # without the interpreter's finalization (exit_now says why)
