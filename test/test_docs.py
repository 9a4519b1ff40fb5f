"""The documentation says what the code does: the configuration reference is generated from the schema, and
every relative link of the README and the manual's pages leads to a file that exists."""

from __future__ import annotations

import re

from helpers import ROOT

from avc_ros.config_reference import reference


def test_the_configuration_reference_is_the_schemas():
    """docs/configuration.md is what ``python -m avc_ros.config_reference`` writes now: a parameter added,
    removed or changed without regenerating it fails here."""
    assert (ROOT / "docs" / "configuration.md").read_text() == reference(), (
        "docs/configuration.md is stale: python -m avc_ros.config_reference > docs/configuration.md"
    )


def test_every_relative_link_of_the_readme_and_the_manual_exists():
    pages = [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("*.md"))]
    missing = []
    for page in pages:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue
            path = (page.parent / target.split("#")[0]).resolve()
            if not path.exists():
                missing.append(f"{page.relative_to(ROOT)}: {target}")
    assert not missing, missing
