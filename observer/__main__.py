import sys

from observer.node import main

sys.exit(main())
