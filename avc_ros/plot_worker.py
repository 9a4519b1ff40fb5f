"""A process that draws figures: it imports matplotlib at once, then draws what it is sent.

``avc analyze`` starts it before reading the recording, so that matplotlib's
import (about a third of a second) and the drawing run beside the reading and
the metrics on a second core. The job arrives on stdin as a pickled list of
``(plotting function name, args, kwargs)``; the answer on stdout is a pickled
``None`` (all written) or the exception that stopped it.
"""

from __future__ import annotations

import os
import pickle
import sys


def main() -> int:
    from . import plotting  # imports matplotlib: the reason this process exists

    try:
        jobs = pickle.load(sys.stdin.buffer)
    except EOFError:  # the parent needs no figures after all (or died)
        return 0
    result = None
    try:
        for name, args, kwargs in jobs:
            getattr(plotting, name)(*args, **kwargs)
    except Exception as e:  # noqa: BLE001 -- handed to the parent, which raises it
        result = e
    pickle.dump(result, sys.stdout.buffer)
    sys.stdout.buffer.flush()
    return 0


if __name__ == "__main__":
    status = main()
    sys.stdout.flush()
    sys.stderr.flush()
    # every figure is written and closed, the answer flushed: the interpreter's teardown (0.1 s with matplotlib
    # loaded, which the parent would wait for) has nothing left to do
    os._exit(status)
