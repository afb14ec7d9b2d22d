"""What a swarm process sets before numpy loads."""

from __future__ import annotations

import os


def one_blas_thread() -> None:
    """numpy's OpenBLAS starts a worker thread per extra core as it loads, and that cost each robot process
    0.15 s of CPU to start (median of 8, `import agent.process`: 0.49 s against 0.35 s), 201 of them on two
    cores. Nothing here multiplies matrices. Call before numpy is imported; a value already set wins."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
