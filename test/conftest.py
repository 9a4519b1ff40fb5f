import os

import pytest

from avc_ros.net.domains import ensure_session_domain

# Nothing the tests start may leave this machine, and concurrent runs must not meet: a ROS domain held by this
# session alone (a file lock), unless the user set one. Under pytest-xdist each worker is a session of its own:
# the domain its controller chose (marked in AVC_TEST_SESSION_DOMAIN) is given up for one the worker holds, so
# that two workers' graphs never meet; a domain the user set is kept, and then the tests run in one worker
# (pytest_xdist_auto_num_workers below).
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
_USER_DOMAIN = os.environ.get("ROS_DOMAIN_ID", "").strip() not in ("", os.environ.get("AVC_TEST_SESSION_DOMAIN"))
if not _USER_DOMAIN:
    os.environ.pop("ROS_DOMAIN_ID", None)
os.environ["AVC_TEST_SESSION_DOMAIN"] = "" if _USER_DOMAIN else str(ensure_session_domain())
if _USER_DOMAIN:
    ensure_session_domain()


@pytest.hookimpl(optionalhook=True)  # a hook of pytest-xdist: unknown without it (-p no:xdist)
def pytest_xdist_auto_num_workers(config):
    """``-n auto``: one worker per core, or one when the user set ROS_DOMAIN_ID (the workers would share it)."""
    return 1 if _USER_DOMAIN else None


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


@pytest.fixture(autouse=True)
def _a_fast_test_starts_no_interpreter(request, monkeypatch):
    """``make test-fast`` runs the tests marked neither ``graph`` nor ``slow``: in-process ones. A test that
    starts a Python interpreter (``avc``, a node, a worker) or forks without the ``slow`` (or ``graph``) marker
    fails, naming the marker, so that the fast tier stays what its name says."""
    if request.node.get_closest_marker("slow") or request.node.get_closest_marker("graph"):
        return
    import subprocess
    import sys

    def refused(what):
        pytest.fail(f"{request.node.nodeid} starts {what}: mark it @pytest.mark.slow", pytrace=False)

    popen = subprocess.Popen.__init__

    def checked(self, args, *a, **kw):
        argv = [args] if isinstance(args, (str, bytes, os.PathLike)) else list(args)
        first = os.fsdecode(argv[0]) if argv else ""
        if first == sys.executable or os.path.basename(first).startswith("python"):
            refused(f"a Python interpreter ({' '.join(map(str, argv[:3]))})")
        popen(self, args, *a, **kw)

    monkeypatch.setattr(subprocess.Popen, "__init__", checked)
    monkeypatch.setattr(os, "fork", lambda: refused("a fork"))
