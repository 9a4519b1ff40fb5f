"""The errors of the bag package."""

from __future__ import annotations

from contextlib import contextmanager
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


@contextmanager
def writing(path: str | Path):
    """Translate an OSError raised inside the block into an :class:`OutputError` naming ``path``."""
    try:
        yield
    except OutputError:
        raise
    except OSError as e:
        raise OutputError(path, e) from None
