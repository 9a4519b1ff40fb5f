"""The configuration reference (docs/configuration.md), generated from the parameter schema and the built-in
plug-ins' own parameters, so that it cannot drift from the code (a test compares the file with this).

    python -m avc_ros.config_reference > docs/configuration.md

Only the plug-ins avc_ros ships are listed: a plug-in installed from another package documents its own.
"""

from __future__ import annotations

import sys

from .config import PLUGINS, SCHEMA, plugin_params, registry
from .core.params import Param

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
    """The whole reference as Markdown: every section, then each built-in plug-in's own parameters
    (:data:`avc_ros.core.plugins.BUILTINS`)."""
    out = [HEADER]
    for section, params in SCHEMA.items():
        out += [f"## `{section}`", ""]
        out += _table(params)
        out.append("")
        if section in PLUGINS:
            for name in registry(section).builtins:
                own = plugin_params(section, name)
                out += [f"### `{section}` with `{PLUGINS[section]}: {name}`", ""]
                out += _table(own) if own else ["No parameters of its own."]
                out.append("")
    return "\n".join(out).rstrip("\n") + "\n"


if __name__ == "__main__":
    sys.stdout.write(reference())
