import os

import pytest

from avc_ros.domains import ensure_session_domain

# Nothing the tests start may leave this machine, and concurrent runs must not meet: a ROS domain held by this
# session alone (a file lock), unless the user set one.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
ensure_session_domain()

DURATION = 1.0  # s of sample time of the shared graph run: identification (0.3 s) and the first of the control


@pytest.fixture(scope="session")
def lockstep_run(tmp_path_factory):
    """One ``avc run`` in lockstep (the recording several test modules read): (output dir, CompletedProcess)."""
    from helpers import avc

    out = tmp_path_factory.mktemp("lockstep")
    r = avc("run", "--duration", str(DURATION), "--out", str(out), timeout=180)
    return out, r


@pytest.fixture(scope="session")
def colcon_install(tmp_path_factory):
    """The package built once per session with colcon into a temporary prefix (helpers.ColconInstall)."""
    from helpers import ColconInstall

    return ColconInstall(tmp_path_factory.mktemp("colcon"))
