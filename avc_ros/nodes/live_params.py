"""The graph's ROS parameters and Trigger services for the live view's clients (Foxglove's Parameters and
Services capabilities).

A client names a parameter ``NODE.PARAM`` (``controller_node.omega_n``): the
node of that name in the live node's namespace, and its parameter. Reads and
sets go through the node's own parameter services (``get_parameters``,
``list_parameters``, ``set_parameters``: what ``ros2 param get / set`` call),
so a set is checked by the node exactly as ``ros2 param set`` is, and a
refusal carries the node's own reason. Changes (from any client, ``ros2 param
set`` included) reach the subscribed clients from ``/parameter_events``.

The server's thread asks and waits for the answer (at most ``timeout`` s each);
the parameter clients are made and called on the node's executor (a 20 ms
timer takes the calls over; the events executor has no guard conditions), as
rclpy's entities want.
"""

from __future__ import annotations

import threading


class GraphParameters:
    """``get`` / ``set`` of :class:`avc_ros.net.live.LiveBridge`'s ``parameters``, on the graph's nodes."""

    def __init__(self, node, timeout: float = 5.0):
        from rcl_interfaces.msg import ParameterEvent
        from rclpy.qos import qos_profile_parameter_events

        self.node, self.timeout = node, timeout
        self._clients: dict = {}
        self._jobs: list = []
        self._lock = threading.Lock()
        self.on_change = None  # callable([(name, value)]) for parameter events of the graph's nodes
        node.create_subscription(ParameterEvent, "/parameter_events", self._on_event, qos_profile_parameter_events)
        from .process import steady_clock

        node.create_timer(0.02, self._run_jobs, clock=steady_clock())

    def _run_jobs(self) -> None:
        """On the executor: make the clients asked for and start their calls."""
        from rclpy.parameter_client import AsyncParameterClient

        if not self._jobs:
            return
        with self._lock:
            jobs, self._jobs = self._jobs, []
        for node, call, done, box in jobs:
            client = self._clients.get(node)
            if client is None and node:
                client = self._clients[node] = AsyncParameterClient(self.node, node)
            try:
                future = call(client)
            except Exception as e:  # noqa: BLE001 -- handed to the waiting thread
                box.append(e)
                done.set()
                continue
            if future is None:  # not a call: the answer is the client's own (services_are_ready)
                box.append(client)
                done.set()
                continue
            future.add_done_callback(lambda f, box=box, done=done: (box.append(f.result()), done.set()))

    def on_executor(self, call, what: str):
        """``call()`` (which returns an rclpy Future) on the executor; the Future's result, or TimeoutError."""
        return self._call("", lambda _client: call(), what)

    def _call(self, node: str, call, what: str):
        """``call(client)`` on the executor for the parameter client of ``node``; its answer, or TimeoutError."""
        done, box = threading.Event(), []
        with self._lock:
            self._jobs.append((node, call, done, box))
        if not done.wait(self.timeout) or not box or box[0] is None:
            raise TimeoutError(f"{what}: no answer within {self.timeout} s")
        if isinstance(box[0], Exception):
            raise box[0]
        return box[0]

    def nodes(self) -> list[str]:
        """The other nodes of the live node's namespace (hidden ones left out)."""
        me, ns = self.node.get_name(), self.node.get_namespace()
        names = {n for n, space in self.node.get_node_names_and_namespaces() if space == ns}
        return sorted(n for n in names if n != me and not n.startswith("_"))

    def _split(self, full: str) -> tuple[str, str]:
        node, sep, name = full.partition(".")
        if not sep or not node or not name:
            raise ValueError(f"parameter {full!r}: expected NODE.PARAMETER, e.g. controller_node.omega_n")
        return node, name

    def get(self, names: list[str]) -> list[tuple[str, object]]:
        """[(NODE.PARAM, value)]: those named, or every parameter of every node for no names."""
        from rclpy.parameter import parameter_value_to_python

        wanted: dict[str, list[str]] = {}
        if names:
            for full in names:
                node, name = self._split(full)
                wanted.setdefault(node, []).append(name)
        else:
            for node in self.nodes():
                listed = self._call(node, lambda c: c.list_parameters(), f"{node}/list_parameters")
                wanted[node] = sorted(listed.result.names)
        out = []
        for node, params in wanted.items():
            if not self._call(node, lambda c: None, node).services_are_ready():
                continue  # no such node (yet): nothing to say; its parameters come as events when it starts
            response = self._call(node, lambda c, p=params: c.get_parameters(p), f"{node}/get_parameters")
            for name, value in zip(params, response.values, strict=False):
                if value.type:  # 0: not set (no such parameter)
                    out.append((f"{node}.{name}", parameter_value_to_python(value)))
        return out

    def set(self, items: list[tuple[str, object]]) -> list[tuple[str, bool, str]]:
        """Set each NODE.PARAM through the node's set_parameters service: [(NODE.PARAM, accepted, reason)]."""
        from rclpy.parameter import Parameter

        out = []
        for full, value in items:
            node, name = self._split(full)
            try:
                param = Parameter(name, value=value)
            except TypeError as e:
                out.append((full, False, f"value {value!r}: {e}"))
                continue
            response = self._call(node, lambda c, p=param: c.set_parameters([p]), f"{node}/set_parameters")
            result = response.results[0]
            out.append((full, bool(result.successful), result.reason))
        return out

    def _on_event(self, event) -> None:
        from rclpy.parameter import parameter_value_to_python

        node = event.node.rpartition("/")[2]
        if self.on_change is None or event.node.rpartition("/")[0] + "/" != _slash(self.node.get_namespace()):
            return
        changed = [(f"{node}.{p.name}", parameter_value_to_python(p.value))
                   for p in (*event.new_parameters, *event.changed_parameters)]  # fmt: skip
        if changed:
            self.on_change(changed)


def _slash(ns: str) -> str:
    return ns if ns.endswith("/") else ns + "/"


#: The service type the live view offers its clients, and its ros2msg definitions (request, response).
TRIGGER = ("std_srvs/srv/Trigger", "", "bool success\nstring message\n")


class GraphServices:
    """The graph's ``std_srvs/srv/Trigger`` services (``/identifier_node/restart``, ``/plant_node/reset_fault``)
    for the live view's clients (Foxglove's Services capability): found in the graph every 2 s and added to
    ``bridge``; a client's call (CDR) is made on the ROS service and its response returned as CDR. Every 2 s
    too, while a client is subscribed to it, the connection graph (:meth:`publish_graph`)."""

    def __init__(self, node, bridge, parameters: GraphParameters):
        from .process import steady_clock

        self.node, self.bridge, self.calls = node, bridge, parameters
        self.offered: set[str] = set()
        self._clients: dict = {}
        node.create_timer(2.0, self.discover, clock=steady_clock())

    def discover(self) -> None:
        if self.bridge.graph_wanted():
            self.publish_graph()
        me = self.node.get_fully_qualified_name()
        prefix = _slash(self.node.get_namespace())
        for name, types in self.node.get_service_names_and_types():
            if TRIGGER[0] not in types or name in self.offered or not name.startswith(prefix):
                continue
            if name.startswith(me + "/"):
                continue
            from std_srvs.srv import Trigger

            self._clients[name] = self.node.create_client(Trigger, name)
            self.bridge.add_service(name, *TRIGGER, lambda payload, n=name: self.call(n, payload))
            self.offered.add(name)

    def call(self, name: str, payload: bytes) -> bytes:
        """A client's Trigger request (CDR) on the ROS service ``name``: the response, CDR."""
        from rclpy.serialization import deserialize_message, serialize_message
        from std_srvs.srv import Trigger

        request = deserialize_message(payload, Trigger.Request) if payload else Trigger.Request()
        response = self.calls.on_executor(lambda: self._clients[name].call_async(request), name)
        return serialize_message(response)

    def publish_graph(self) -> None:
        """The ROS graph as Foxglove's connection graph: each topic's publishing and subscribing nodes, each
        service's node (fully qualified names)."""
        node = self.node
        published, subscribed, services = {}, {}, {}
        for topic, _types in node.get_topic_names_and_types():
            pubs = {_fqn(i.node_namespace, i.node_name) for i in node.get_publishers_info_by_topic(topic)}
            subs = {_fqn(i.node_namespace, i.node_name) for i in node.get_subscriptions_info_by_topic(topic)}
            if pubs:
                published[topic] = pubs
            if subs:
                subscribed[topic] = subs
        for name, ns in node.get_node_names_and_namespaces():
            for service, _types in node.get_service_names_and_types_by_node(name, ns):
                services.setdefault(service, set()).add(_fqn(ns, name))
        self.bridge.publish_graph(published, subscribed, services)


def _fqn(ns: str, name: str) -> str:
    return _slash(ns) + name
