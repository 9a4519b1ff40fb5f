"""Plug-ins found by name: the built-ins, and classes other packages register in an entry-point group.

Drivers (``avc_ros.drivers``) and disturbance estimators (``avc_ros.estimators``) are both
found this way; a third-party package adds one without forking::

    [project.entry-points."avc_ros.drivers"]
    my_ecp = "my_package.driver:MyEcpDriver"
"""

from __future__ import annotations

import importlib


class Registry:
    """The classes of one entry-point ``group`` that subclass ``base``.

    ``builtins`` maps names to ``"module:Class"`` (found also in a source tree that is not
    installed); ``selector`` is the parameter that names a plug-in (for messages); ``error`` the
    exception type raised for an unknown or broken one.
    """

    def __init__(self, group: str, kind: str, selector: str, base: type, builtins: dict[str, str], error: type):
        self.group, self.kind, self.selector, self.base = group, kind, selector, base
        self.builtins, self.error = builtins, error

    def available(self) -> dict[str, object]:
        """name -> entry point (or "module:Class") of every registered plug-in."""
        from importlib.metadata import entry_points  # 20 ms to import: not before a plug-in is looked up

        found: dict[str, object] = {ep.name: ep for ep in entry_points(group=self.group)}
        for name, target in self.builtins.items():
            found.setdefault(name, target)
        return found

    def get(self, name: str) -> type:
        """The class registered as ``name``; raises ``error`` naming the registered ones."""
        known = self.available()
        if name not in known:
            raise self.error(
                f"{self.selector} = {name!r}: no such {self.kind} (registered: {', '.join(sorted(known))})"
            )
        ep = known[name]
        try:
            if isinstance(ep, str):
                module, _, attr = ep.partition(":")
                cls = getattr(importlib.import_module(module), attr)
            else:
                cls = ep.load()
        except Exception as e:  # a broken third-party package: say which and why
            raise self.error(f"{self.selector} = {name!r}: cannot load {ep}: {e}") from None
        if not (isinstance(cls, type) and issubclass(cls, self.base)):
            where = f"{self.base.__module__}.{self.base.__name__}"
            raise self.error(f"{self.selector} = {name!r}: {cls} is not an {where}")
        return cls
