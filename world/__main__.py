import sys

from agent.startup import one_blas_thread, outlast_the_terminal, quiet_interrupt, whole_lines_on_stderr

quiet_interrupt()
one_blas_thread()  # before numpy loads
outlast_the_terminal()
whole_lines_on_stderr()

from world.process import main  # noqa: E402

sys.exit(main())
