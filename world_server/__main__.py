import sys

from world_server.node import main

sys.exit(main())
