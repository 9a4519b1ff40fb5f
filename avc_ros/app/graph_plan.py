"""The node graph as plain data: which nodes, their names, parameter files and overrides (no rclpy, no launch).

``avc run`` (:mod:`avc_ros.app.graph`) and ``launch/avc.launch.py`` both build their processes from
:func:`graph_nodes`, so they cannot disagree. The overrides of a node are its own parameters (the launch file
passes them as a dict to a ``Node`` with ``name=``, which launch_ros writes under the node's name; ``avc run``
writes them into a second parameter file under ``/**/NODE``): a later file beats the shared one, whereas a
plain ``-p`` (``/**``) would lose against the file's node section.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .. import interfaces as ifc

#: The graph's two layouts: every node a process of its own, or the loop's nodes composed in one.
LAYOUTS = ("composed", "processes")
#: The process that hosts the loop's nodes in the composed layout, and the nodes it hosts.
LOOP = "loop_container"
COMPOSED_NODES = ("plant_node", "controller_node")
#: In lockstep the identifier is hosted too: the controller waits for the estimate of every sample, so the
#: estimate's two process crossings per sample (state out, estimate back) were the loop's pace; hosted, a
#: 10 s lockstep run went from 0.70-1.02x to 0.99-2.07x real time (bench/graph_bench.py measures it).
#: In realtime the identifier stays in its own process, on the other core, off the critical path.
COMPOSED_NODES_LOCKSTEP = (*COMPOSED_NODES, "identifier_node")


def composed_nodes(lockstep: bool) -> tuple[str, ...]:
    """The nodes the loop process hosts in the composed layout, in this timing mode."""
    return COMPOSED_NODES_LOCKSTEP if lockstep else COMPOSED_NODES


@dataclass
class NodeSpec:
    """One process of the graph: its node (or, for the container, the nodes it hosts, each with its own
    overrides), its parameter files, and its executable (``ros2 run avc_ros EXECUTABLE``)."""

    name: str  # node name (also the executable)
    params_files: list[str]
    overrides: dict = field(default_factory=dict)
    hosted: list[NodeSpec] = field(default_factory=list)

    @property
    def executable(self) -> str:
        return self.name

    def node_overrides(self) -> dict[str, dict]:
        """node name -> overrides, for this process's node and the nodes it hosts."""
        out = {self.name: dict(self.overrides)} if self.overrides else {}
        for h in self.hosted:
            out.update(h.node_overrides())
        return out

    def overrides_yaml(self, extra: dict[str, dict] | None = None) -> str:
        """The overrides of this process's node(s) (and ``extra``: node -> more values) as a parameter file
        under ``/**/NODE`` keys: given after the shared file, it wins over that file's node sections."""
        import yaml

        merged = self.node_overrides()
        for node, values in (extra or {}).items():
            merged[node] = {**merged.get(node, {}), **values}
        data = {f"/**/{node}": {"ros__parameters": values} for node, values in merged.items()}
        return yaml.safe_dump(data, sort_keys=False)


def graph_nodes(
    params_file: str,
    bag: str,
    lockstep: bool,
    record: bool = True,
    duration: float | None = None,
    managed: bool = False,
    layout: str = "processes",
    live_port: int | None = None,
) -> list[NodeSpec]:
    """The graph's processes in start order. ``managed``: the caller performs the plant's lifecycle transitions
    and a fault ends the plant's process (``avc run``); otherwise the plant configures and activates itself.
    ``duration`` (s; None = the parameter file's) bounds the run. ``layout``: :data:`LAYOUTS`; ``composed``
    puts the plant and the controller into one process, :data:`LOOP` (in lockstep the identifier too:
    :func:`composed_nodes`; the recorder stays off the critical path, in a process of its own).
    ``live_port``: also ``live_node`` (Foxglove), on that port."""
    if layout not in LAYOUTS:
        raise ValueError(f"layout {layout!r}: expected one of {', '.join(LAYOUTS)}")
    sim_time = {"use_sim_time": True} if lockstep else {}
    nodes = []
    if live_port is not None:
        nodes.append(NodeSpec("live_node", [params_file], {"port": int(live_port), "parameters_file": params_file}))
    if record:
        overrides = {"output": bag, "subscribe_last": ifc.STATE_TOPIC, "parameters_file": params_file}
        if managed:  # avc run stops the recorder after every other node has exited: only what is queued is left
            overrides["drain_quiet"] = 0.05
        nodes.append(NodeSpec("recorder_node", [params_file], overrides))
    nodes.append(NodeSpec("identifier_node", [params_file], dict(sim_time)))
    nodes.append(NodeSpec("controller_node", [params_file], dict(sim_time)))
    # the plant starts once the identifier, the controller (and the recorder) take its state; the recorder
    # subscribes to the state last, once it has every other publisher: nothing is published unrecorded
    # (the live node subscribes too: it must not stand in for the recorder)
    takers = ["identifier_node", "controller_node"] + (["recorder_node"] if record else [])
    takers += ["live_node"] if live_port is not None else []
    plant = {
        "wait_for_subscribers": len(takers),
        "wait_for_nodes": ",".join(takers),  # by name: a foreign subscriber of the state cannot stand in
        "autostart": not managed,
        "exit_on_fault": managed,
    }
    if duration is not None:
        plant["duration"] = float(duration)
    nodes.append(NodeSpec("plant_node", [params_file], plant))
    if layout == "composed":
        names = composed_nodes(lockstep)
        hosted = [n for n in nodes if n.name in names]
        loop = NodeSpec(LOOP, [params_file], {"nodes": ",".join(names)}, hosted)
        nodes = [n for n in nodes if n.name not in names] + [loop]
    return nodes
