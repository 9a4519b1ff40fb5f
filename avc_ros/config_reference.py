"""The configuration reference (docs/configuration.md), generated from the parameter schema and the built-in
plug-ins' own parameters, so that it cannot drift from the code (a test compares the file with this).

    python -m avc_ros.config_reference > docs/configuration.md

Only the plug-ins avc_ros ships are listed: a plug-in installed from another package documents its own.
"""

from __future__ import annotations

import sys

from .config import PLUGINS, SCHEMA, plugin_params
from .core.params import Param

#: the plug-ins avc_ros ships, per section (the registries hold these plus whatever is installed)
BUILTIN_PLUGINS = {
    "plant_node": ("sim", "udp"),
    "identifier_node": ("algebraic", "algebraic_tracking", "algebraic_ekf", "anf", "rls_ar", "sdft", "ekf"),
    "controller_node": ("chapter", "robust", "excitation"),
}

HEADER = """# Configuration reference

Every parameter of every section of a parameter file (`config/avc.yaml`, `--params-file`, `--set
NODE.PARAM=VALUE`, `ros2 param`), with its default, its rule and its description (units in SI). Generated
from the schema (`avc_ros/config.py`) and the built-in plug-ins' `PARAMS` by
`python -m avc_ros.config_reference > docs/configuration.md`; a test fails when this file is stale.

The model keys (m1, m2, k1, k2, k1p, k2p) belong in the `/**` section, shared by every node; a value in
`plant_node` overrides them for the simulated plant only. A plug-in's own parameters sit in its node's
section and take effect while that plug-in is selected (`plant_node.driver`, `identifier_node.method`,
`controller_node.scheme`).
"""


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"' if v else '""'
    return repr(v)


def _table(params: dict[str, Param]) -> list[str]:
    rows = ["| parameter | default | rule | description |", "|---|---|---|---|"]
    for key in sorted(params):
        p = params[key]
        text = p.description.replace("|", "\\|")
        rows.append(f"| `{key}` | `{_value(p.default)}` | {p.rule() or '-'} | {text} |")
    return rows


def reference() -> str:
    """The whole reference as Markdown. Raises AssertionError when a registry's built-ins are not all listed in
    :data:`BUILTIN_PLUGINS` (a new built-in must be documented)."""
    from .core.control import SCHEMES
    from .core.estimator import BUILTINS as ESTIMATORS
    from .drivers.base import BUILTINS as DRIVERS

    for section, names in (("plant_node", DRIVERS), ("identifier_node", ESTIMATORS), ("controller_node", SCHEMES)):
        assert set(names) == set(BUILTIN_PLUGINS[section]), f"{section}: built-ins {sorted(names)}"
    out = [HEADER]
    for section, params in SCHEMA.items():
        out += [f"## `{section}`", ""]
        out += _table(params)
        out.append("")
        if section in PLUGINS:
            for name in BUILTIN_PLUGINS[section]:
                own = plugin_params(section, name)
                out += [f"### `{section}` with `{PLUGINS[section]}: {name}`", ""]
                out += _table(own) if own else ["No parameters of its own."]
                out.append("")
    return "\n".join(out).rstrip("\n") + "\n"


if __name__ == "__main__":
    sys.stdout.write(reference())
