"""The vform command line: launcher, fault injection, benchmarks."""
