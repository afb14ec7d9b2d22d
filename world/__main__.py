import sys

from world.process import main

sys.exit(main())
