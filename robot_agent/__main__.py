import sys

from robot_agent.node import main

sys.exit(main())
