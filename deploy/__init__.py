"""The vform command line: launcher, fault injection, benchmarks."""

from agent.startup import one_blas_thread

one_blas_thread()  # vform agent, world and viz are swarm processes too; numpy is not loaded yet
