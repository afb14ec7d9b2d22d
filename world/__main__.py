import sys

from agent.startup import swarm_process

swarm_process()

from world.process import main  # noqa: E402

sys.exit(main())
