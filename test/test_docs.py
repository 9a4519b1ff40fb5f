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


def _layer_table() -> list[tuple[str, set[str], bool]]:
    """(layer, its modules, may import rclpy) of docs/architecture.md's table, bottom layer first."""
    import re

    rows = []
    for line in (ROOT / "docs" / "architecture.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[0] not in ("layer", "---") and "`" in cells[1]:
            names = {n.rstrip("/").removesuffix(".py") for n in re.findall(r"`([^`]+)`", cells[1])}
            rows.append((cells[0], names, cells[2].startswith("yes")))
    return rows


def _imports(path) -> set[str]:
    """The top-level avc_ros modules and packages ``path`` imports, at any depth of the file (function-level
    imports too), and 'rclpy' if it imports rclpy."""
    import ast

    rel = path.relative_to(ROOT).with_suffix("").parts
    package = list(rel[:-1]) if rel[-1] != "__init__" else list(rel[:-1])
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                full = [*base, *(node.module.split(".") if node.module else [])]
                names = [full + [a.name] for a in node.names] if node.module is None else [full]
            else:
                names = [(node.module or "").split(".")]
        elif isinstance(node, ast.Import):
            names = [a.name.split(".") for a in node.names]
        for parts in names:
            if parts[0] == "rclpy":
                found.add("rclpy")
            elif parts[0] == "avc_ros" and len(parts) > 1:
                found.add(parts[1])
    return found


def test_the_layer_table_holds_every_module_and_no_module_imports_upwards():
    package = ROOT / "avc_ros"
    table = _layer_table()
    assert [t[0] for t in table][:1] == ["numerics"] and len(table) >= 4, table
    level = {}
    for i, (_, names, _) in enumerate(table):
        for n in names:
            assert n not in level, f"{n} is in two layers"
            level[n] = i
    tops = {p.stem if p.is_file() else p.name for p in package.iterdir()}
    tops = {
        t
        for t in tops
        if (not t.startswith("_") or t == "__main__") and ((package / t).is_dir() or (package / f"{t}.py").is_file())
    }
    tops = {t for t in tops if (package / t / "__init__.py").exists() or (package / f"{t}.py").exists()}
    assert tops - set(level) == set(), f"not in docs/architecture.md's layer table: {sorted(tops - set(level))}"
    assert set(level) - tops == set(), f"in the layer table, not in the package: {sorted(set(level) - tops)}"
    upward = []
    for path in sorted(package.rglob("*.py")):
        rel = path.relative_to(package).parts
        if rel[0] == "__init__.py":
            continue
        top = rel[0].removesuffix(".py")
        for target in _imports(path):
            if target == "rclpy":
                if not table[level[top]][2]:
                    upward.append(f"{path.relative_to(ROOT)} imports rclpy ({table[level[top]][0]})")
            elif target in level and level[target] > level[top]:
                upward.append(
                    f"{path.relative_to(ROOT)} ({table[level[top]][0]}) imports {target} ({table[level[target]][0]})"
                )
    assert not upward, "\n".join(upward)
