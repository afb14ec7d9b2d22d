import sys

from viz.logger import main

sys.exit(main())
