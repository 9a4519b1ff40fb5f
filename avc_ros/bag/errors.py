"""The errors of the bag package."""

from __future__ import annotations

import os
import stat
from contextlib import contextmanager, suppress
from pathlib import Path


class BagError(Exception):
    """A recording that cannot be used; the message names the file and what is wrong."""


class OutputError(BagError, OSError):
    """A file the library writes (a bag, metrics.json, a figure) could not be written: a full disk, no permission.

    Both a :class:`BagError` (the command line's one-line error, exit status 2)
    and the :class:`OSError` it translates (``errno``, ``strerror`` and
    ``filename`` are the system's), so that code catching either still works.
    """

    def __init__(self, path: str | Path, error: OSError):
        super().__init__(error.errno, error.strerror or str(error), str(path))

    def __str__(self) -> str:
        return f"{self.filename}: cannot write: {self.strerror}"

    def __reduce__(self):
        # picklable (a figure drawn in a child process raises it in the parent): rebuilt from the path and
        # an OSError with the same errno and text
        return (OutputError, (self.filename, OSError(self.errno, self.strerror)))


def _identity(path: str | Path):
    """What identifies the content of the regular file ``path`` (inode, size, mtime); None if there is none."""
    try:
        st = os.lstat(path)
    except OSError:
        return None
    return (st.st_ino, st.st_size, st.st_mtime_ns) if stat.S_ISREG(st.st_mode) else None


@contextmanager
def writing(path: str | Path, keep_partial: bool = False):
    """Translate an OSError raised inside the block into an :class:`OutputError` naming ``path``.

    A file the block created or changed before it failed (a full disk: a 0-byte or half-written
    metrics.json, figure or archive) is removed, unless ``keep_partial`` (a bag: what it holds is kept). A
    file the block did not touch (it could not even be opened) stays, and so does anything not a regular file
    (a symbolic link, a device).
    """
    before = _identity(path)
    try:
        yield
    except OSError as e:
        after = _identity(path)
        if not keep_partial and after is not None and after != before:
            with suppress(OSError):
                os.unlink(path)
        if isinstance(e, OutputError):
            raise
        raise OutputError(path, e) from None
