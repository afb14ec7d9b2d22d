import sys

from agent.startup import one_blas_thread

one_blas_thread()  # before numpy loads

from world.process import main  # noqa: E402

sys.exit(main())
