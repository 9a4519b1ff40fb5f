"""package.xml declares what the code imports: exec_depend for the package and its launch file, test_depend
for what only the tests and benchmarks use; the pip-only libraries (no rosdep key) are in the requirements
files instead. Walks every import statement (also those inside functions)."""

from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ET

from helpers import ROOT

#: Python module -> rosdep key, where they differ (ROS packages are imported under their own name).
ROSDEP = {
    "numpy": "python3-numpy",
    "numba": "python3-numba",
    "scipy": "python3-scipy",
    "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "rich": "python3-rich",
    "pytest": "python3-pytest",
    "hypothesis": "python3-hypothesis",
    "websockets": "python3-websockets",
}
#: Python module -> pip distribution, for libraries without a rosdep key (pip install -r requirements*.txt).
PIP_ONLY = {
    "mcap": "mcap",
    "rosbags": "rosbags",
    "mcap_ros2": "mcap-ros2-support",
    "zstandard": "zstandard",
    "lz4": "lz4",
    "foxglove": "foxglove-sdk",
}
#: Python module -> the setup.py extra that installs it: optional at run time (the code says what to install when
#: it is missing), so not an exec_depend; the tests use it, so it is pinned in requirements-dev.txt.
OPTIONAL = {"distributed": "dask"}
# the package, the test modules (helpers, conftest, and test modules whose fixtures others share), and the
# benchmarks (tests run their table functions on short runs)
LOCAL = {"avc_ros"} | {p.stem for p in (ROOT / "test").glob("*.py")} | {p.stem for p in (ROOT / "bench").glob("*.py")}


def imported(paths) -> dict[str, str]:
    """Top-level module -> the first file importing it (stdlib and the project's own modules left out)."""
    found = {}
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names and top not in LOCAL and top not in OPTIONAL:
                    found.setdefault(top, str(path.relative_to(ROOT)))
    return found


def declared(tag: str) -> set[str]:
    root = ET.parse(ROOT / "package.xml").getroot()
    return {e.text.strip() for e in root.iter(tag)}


def requirements(name: str) -> set[str]:
    text = (ROOT / name).read_text()
    return {re.split(r"[=<>\[ ;]", line.strip())[0].lower() for line in text.splitlines() if line.strip()[:1].isalpha()}


def split(modules: dict[str, str]):
    ros = {ROSDEP.get(m, m): f for m, f in modules.items() if m not in PIP_ONLY}
    pip = {PIP_ONLY[m]: f for m, f in modules.items() if m in PIP_ONLY}
    return ros, pip


def test_package_xml_declares_exactly_what_is_imported():
    runtime = imported([*(ROOT / "avc_ros").rglob("*.py"), *(ROOT / "launch").glob("*.py")])
    tests = imported([*(ROOT / "test").rglob("*.py"), *(ROOT / "bench").rglob("*.py")])
    run_ros, run_pip = split(runtime)
    test_ros, test_pip = split({m: f for m, f in tests.items() if m not in runtime})
    exec_depends, test_depends = declared("exec_depend"), declared("test_depend")

    missing = {k: f for k, f in run_ros.items() if k not in exec_depends}
    assert not missing, f"imported at run time, not an exec_depend in package.xml: {missing}"
    unused = exec_depends - set(run_ros)
    assert not unused, f"exec_depend in package.xml that no module or launch file imports: {sorted(unused)}"
    missing = {k: f for k, f in test_ros.items() if k not in test_depends}
    assert not missing, f"imported by tests only, not a test_depend in package.xml: {missing}"
    unused = test_depends - set(test_ros)
    assert not unused, f"test_depend in package.xml that no test imports (or a runtime one): {sorted(unused)}"

    req, dev = requirements("requirements.txt"), requirements("requirements-dev.txt")
    assert set(run_pip) <= req, f"pip-only runtime libraries missing from requirements.txt: {run_pip}"
    assert set(test_pip) <= dev, f"pip-only test libraries missing from requirements-dev.txt: {test_pip}"
    assert not set(test_pip) & req, "test-only libraries belong in requirements-dev.txt"
    # scipy is a runtime dependency (avc identify-plant's fit), pinned with the others (a pip install of the
    # package, which has no rosdep, needs it too)
    assert "scipy" in req and "scipy" not in dev
    setup = (ROOT / "setup.py").read_text()
    for dist in run_pip:
        assert f'"{dist}"' in setup, f"{dist} is imported at run time and missing from setup.py install_requires"
    for module, extra in OPTIONAL.items():
        assert re.search(rf'"{extra}": \[[^]]*{module}', setup), f"{module}: no setup.py extra {extra!r} installs it"
        assert any(module in line for line in (ROOT / "requirements-dev.txt").read_text().splitlines()), module
