"""Writing a run's files: errors that name the file, and which errors are the disk's (said in a line, not a
traceback: a long run's recording fills a disk, and a failing one gives EIO)."""

from __future__ import annotations

import errno
from pathlib import Path

DISK_ERRORS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EIO})


def naming(exc: OSError, path) -> OSError:
    """exc as an OSError naming path: a write that fails (a full disk) names no file."""
    return OSError(exc.errno, exc.strerror, str(path))


def write_text(path: Path, text: str) -> None:
    """path.write_text, an error of which names the file."""
    try:
        path.write_text(text)
    except OSError as exc:
        raise naming(exc, path) from None
