"""``python -m avc_ros``: the ``avc`` command line (:mod:`avc_ros.app.cli`)."""

import sys

from .app.cli import main

sys.exit(main())
