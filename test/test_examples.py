"""The example plug-ins of docs/extending.md (examples/avc_example_plugins): pip-installed as a user installs a
package of their own, found through their entry points, and each passes its kind's conformance checks."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from helpers import ROOT, env

EXAMPLE = ROOT / "examples" / "avc_example_plugins"


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The example package pip-installed (its own build, not the source tree) into a directory of its own."""
    target = tmp_path_factory.mktemp("site")
    r = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(EXAMPLE)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    assert (target / "avc_example_plugins-0.1.0.dist-info" / "entry_points.txt").is_file()
    return target


def _avc(site, *args, cwd=None):
    e = env()
    e["PYTHONPATH"] = f"{site}:{ROOT}"
    return subprocess.run([sys.executable, "-m", "avc_ros", *args], capture_output=True, text=True, env=e,
                          cwd=cwd or ROOT, timeout=600)  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("kind,name,checks", [("driver", "offset_sim", 8), ("estimator", "banded_algebraic", 7),
                                              ("law", "faded_chapter", 7)])  # fmt: skip
def test_each_example_passes_its_conformance_checks(site, tmp_path, kind, name, checks):
    r = _avc(site, "conformance", f"--{kind}", name, "--out", str(tmp_path))
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"{checks} of {checks} checks passed" in r.stdout
    report = json.loads((tmp_path / "conformance.json").read_text())
    assert all(c["passed"] for c in report["checks"]) and len(report["checks"]) == checks


SCRIPT = """
import json, sys
import numpy as np
from avc_ros.config import load_config
from avc_ros.drivers import load
from avc_ros.offline.scenarios import run_sim

def first_reads(sets, n=5):
    cfg = load_config(None, sets)
    d = load(cfg.section("plant_node")["driver"])
    d.configure(cfg.section("plant_node")); d.activate()
    out = []
    for _ in range(n):
        s = d.read(0.0); out.append((s.state.x1, s.state.x2)); d.write(1.0)
    return out

plain = first_reads([])
offset = first_reads(["plant_node.driver=offset_sim", "plant_node.offset_x1=0.001", "plant_node.offset_x2=-0.002"])
laws = {}
CHAPTER = ["controller_node.scheme=chapter", "identifier_node.method=algebraic"]  # (config/chapter.yaml's)
for name, sets in {"chapter": [], "faded0": ["controller_node.scheme=faded_chapter", "controller_node.fade_time=0.0"],
                   "faded": ["controller_node.scheme=faded_chapter"]}.items():
    _, r, _ = run_sim(load_config(None, [*CHAPTER, *sets]), 2.0)
    laws[name] = r.series["u"].tolist()
banded_sets = [*CHAPTER, "identifier_node.method=banded_algebraic", "identifier_node.band_low=20.0"]
_, banded, _ = run_sim(load_config(None, banded_sets), 1.0)
print(json.dumps({"plain": plain, "offset": offset, "laws": laws, "banded_fe": banded.series["f_e"].tolist()}))
"""


@pytest.mark.slow
def test_the_examples_do_what_their_docstrings_say(site):
    """offset_sim reads the plain plant plus its offsets; faded_chapter with fade_time 0 is the chapter's law to the
    bit, and with its default fade its largest force of the first second (where the estimate latches) is below the
    chapter's; banded_algebraic with a band that excludes the 12 rad/s disturbance feeds nothing forward."""
    r = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=600,
                       env={**env(), "PYTHONPATH": f"{site}:{ROOT}"}, cwd=ROOT)  # fmt: skip
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout.strip().splitlines()[-1])
    plain, offset = np.array(got["plain"]), np.array(got["offset"])
    np.testing.assert_allclose(offset - plain, np.tile([0.001, -0.002], (len(plain), 1)), rtol=0, atol=1e-15)
    laws = {k: np.array(v) for k, v in got["laws"].items()}
    assert np.array_equal(laws["faded0"], laws["chapter"])
    first = slice(0, int(1.0 / 0.000884))
    assert np.max(np.abs(laws["faded"][first])) < np.max(np.abs(laws["chapter"][first]))
    assert not np.any(np.array(got["banded_fe"]))
