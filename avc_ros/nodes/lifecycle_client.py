"""Lifecycle transitions of a managed node, as ``ros2 lifecycle set`` performs them (used by ``avc run``)."""

from __future__ import annotations

import time
from collections.abc import Callable

from .participant import release_discovery_listener


def _NO_SIGNALS():  # noqa: N802 -- a constant, imported with rclpy
    from rclpy.signals import SignalHandlerOptions

    return SignalHandlerOptions.NO


class LifecycleError(Exception):
    """A transition was refused, or the node's lifecycle services did not answer in time."""


class DuplicateNode(LifecycleError):
    """More than one node of the name is on the domain: whose lifecycle would we drive?"""

    @classmethod
    def of(cls, node_name: str, detail: str = "") -> DuplicateNode:
        return cls(
            f"ROS domain already has /{node_name} (another graph?){detail}; "
            "set another ROS_DOMAIN_ID, or unset it to take a free one"
        )


def nodes_present(names, domain_id: int | None = None, wait: float = 0.7) -> list[str]:
    """Which of the fully qualified node ``names`` exist on the ROS domain (after ``wait`` s of discovery)."""
    import rclpy

    from .process import localhost_default

    localhost_default()
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id, signal_handler_options=_NO_SIGNALS())
    node = rclpy.create_node("avc_run_probe", context=context)
    try:
        wanted = set(names)
        end = time.monotonic() + wait
        found: set = set()
        while time.monotonic() < end:
            seen = {f"{ns.rstrip('/')}/{n}" for n, ns in node.get_node_names_and_namespaces()}
            found = wanted & seen
            time.sleep(0.05)
        return sorted(found)
    finally:
        release_discovery_listener(node)  # it has just discovered the domain: see nodes/participant.py
        node.destroy_node()
        rclpy.shutdown(context=context)


class LifecycleClient:
    """The lifecycle client of a run, on its own participant: create it before the run's processes start,
    so that it has listened for as long as they took to start when :meth:`bring_up` counts the nodes of a
    name (a participant that appears after a foreign node discovers it only some time later, which a
    suite run on a loaded machine showed to be more than the 0.5 s it waited then)."""

    #: how long a new participant takes to discover an existing one (s), usually: a fresh process found a running
    #: node after 0.02-0.1 s in 5 of 8 tries, 1.4-2.1 s in 3 (with 0.5 s the own-plant test missed the foreign
    #: plant in 1 of 4 runs), and a run's plant once saw a rogue publisher only 6 s after it started. Without an
    #: enclave to tell the run's nodes from others (SROS 2 on), the client listens this long before it counts
    #: the nodes of a name. With one, the run goes on at once and watches for foreign nodes to its end
    #: (:meth:`foreign`, avc_ros.app.graph); one found within this time of the claim moves a run that chose its
    #: domain to another
    LISTEN = 3.5

    def __init__(self, domain_id: int | None = None, enclave: str | None = None):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from .process import localhost_default

        localhost_default()
        self.context = rclpy.Context()
        # the client's own node carries the run's enclave: it is one of the run's nodes, not a foreign one. Signals
        # stay the caller's (avc run's handlers): rclpy's own, installed by init and removed by the last shutdown,
        # left SIGINT at its default (the process killed by a third Ctrl-C) once the client was created after them
        args = ["--ros-args", "--enclave", enclave] if enclave else None
        rclpy.init(args=args, context=self.context, domain_id=domain_id, signal_handler_options=_NO_SIGNALS())
        self.enclave = enclave
        self.node = rclpy.create_node("avc_run_lifecycle", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.created = time.monotonic()

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        release_discovery_listener(self.node)  # nodes/participant.py
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)

    def present(self, names, wait: float) -> list[str]:
        """Which of the fully qualified node ``names`` other participants have on the domain, after listening
        ``wait`` s more (this client's own node is not counted): what :func:`nodes_present` finds, on the
        participant the run then keeps, so that the listening before the claim counts towards :attr:`LISTEN`."""
        from collections import Counter

        end = time.monotonic() + wait
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)
        if self.enclave is not None:
            return self.foreign(names)
        seen = Counter(f"{ns.rstrip('/')}/{n}" for n, ns in self.node.get_node_names_and_namespaces())
        seen[f"/{self.node.get_name()}"] -= 1
        return sorted(n for n in set(names) if seen[n] > 0)

    def foreign(self, names) -> list[str]:
        """Which of the fully qualified node ``names`` this client has discovered with an enclave other than its
        own (the run's): another graph's nodes. Takes the discovery events that are waiting first."""
        self.executor.spin_once(timeout_sec=0)
        graph = self.node.get_node_names_and_namespaces_with_enclaves()
        wanted = set(names)
        return sorted(
            {f"{ns.rstrip('/')}/{n}" for n, ns, e in graph if f"{ns.rstrip('/')}/{n}" in wanted and e != self.enclave}
        )

    def named(self, node_name: str) -> list[str]:
        """The enclaves of the nodes called ``/node_name`` seen now."""
        graph = self.node.get_node_names_and_namespaces_with_enclaves()
        return [e for n, ns, e in graph if n == node_name and ns == "/"]

    def bring_up(
        self,
        node_name: str,
        alive: Callable[[], bool],
        timeout: float = 30.0,
        enclave: str | None = None,
        token: str = "",
    ) -> None:
        """configure, then activate ``node_name`` (its ``~/change_state`` service); ``alive()`` false aborts.

        ``enclave``: the enclave the caller's own node was started with (``--enclave``, unique to the run). A
        service request reaches every server of the name, so a foreign ``/NODE`` on the domain would be
        configured too (or instead: a run once drove a foreign plant and waited for ever for its own); the
        caller's node is told from others by its enclave: nothing is sent until the caller's node is seen,
        and any other node of the name seen by then ends the call with :class:`DuplicateNode`. Without an
        enclave the client first listens until :attr:`LISTEN` s after its creation, and any second node of
        the name ends the call.

        ``token``: the run's id (:data:`avc_ros.interfaces.RUN_ID_ENV` of the node's environment). The requests
        then name their transition ``LABEL@TOKEN`` (:func:`run_transition`): the run's plant takes them, and
        any other lifecycle node refuses them (rclpy and rclcpp look a label up, and none is called so), so a
        foreign node discovered between the check and the request is still left alone."""
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState, GetState

        node, executor = self.node, self.executor
        client = node.create_client(ChangeState, f"/{node_name}/change_state")
        states = node.create_client(GetState, f"/{node_name}/get_state")
        deadline = time.monotonic() + timeout
        try:
            # (rclpy's wait_for_service sleeps 0.25 s whenever the server is not there yet: rclpy#58; readiness is
            # polled here, between spins, so the call goes out within a poll of the service appearing)
            while not client.service_is_ready() or (enclave is not None and enclave not in self.named(node_name)):
                executor.spin_once(timeout_sec=0.02)
                if not alive():
                    raise LifecycleError(f"{node_name} exited before its lifecycle services appeared")
                if time.monotonic() > deadline:
                    raise LifecycleError(f"{node_name}/change_state did not appear within {timeout:.0f} s")
            # a second /NODE means another graph's. Without an enclave, only a count tells: after at least one
            # announcement period of the others (this participant has listened since before the run started)
            if enclave is None:
                end = max(time.monotonic() + 0.5, self.created + self.LISTEN)
                while time.monotonic() < end:
                    executor.spin_once(timeout_sec=0.05)
            same = self.named(node_name)
            others = len(same) - 1 if enclave is None else sum(1 for e in same if e != enclave)
            if others > 0:
                raise DuplicateNode.of(node_name, f": {len(same)} nodes of that name")

            def call(cli, request, label: str, wait: float):
                """The service's answer, or None if none came within ``wait`` s."""
                future = cli.call_async(request)
                end = min(time.monotonic() + wait, deadline)
                while not future.done():
                    executor.spin_once(timeout_sec=0.1)
                    if not alive():
                        raise LifecycleError(f"{node_name} exited during {label}")
                    if time.monotonic() > end:
                        cli.remove_pending_request(future)
                        return None
                return future.result()

            # A service's first answer can be lost: Fast DDS drops a response whose writer has not yet matched
            # the client's reader ("failed to send response (timeout)"), and the run then waited for ever. The
            # node has taken the transition by then; its state says so, and an unanswered request is asked again.
            for transition, label, goal in (
                (Transition.TRANSITION_CONFIGURE, "configure", "inactive"),
                (Transition.TRANSITION_ACTIVATE, "activate", "active"),
            ):
                while True:
                    if time.monotonic() > deadline:
                        raise LifecycleError(f"{node_name} did not answer {label} within {timeout:.0f} s")
                    request = Transition(id=transition) if not token else Transition(label=run_transition(label, token))
                    answer = call(client, ChangeState.Request(transition=request), label, 5.0)
                    if answer is not None:
                        if not answer.success and _state(call, states, GetState, label) != goal:
                            # a foreign node of the name may have answered first (it refuses the run's label)
                            if enclave is not None and any(e != enclave for e in self.named(node_name)):
                                raise DuplicateNode.of(node_name)
                            raise LifecycleError(f"{node_name} refused to {label} (its log says why)")
                        break
                    if _state(call, states, GetState, label) == goal:
                        break  # it was taken; only the answer was lost
        finally:
            node.destroy_client(client)
            node.destroy_client(states)


def run_transition(label: str, token: str) -> str:
    """The label of a lifecycle transition requested by the run ``token`` (``configure@avc_run_...``): only a
    node of that run takes it (:func:`parse_run_transition`)."""
    return f"{label}@{token}"


def parse_run_transition(label: str) -> tuple[str, str | None]:
    """(the transition's label, the run's token or None) of a requested label (:func:`run_transition`)."""
    plain, sep, token = label.partition("@")
    return (plain, token) if sep else (label, None)


def bring_up(
    node_name: str,
    alive: Callable[[], bool],
    timeout: float = 30.0,
    domain_id: int | None = None,
    enclave: str | None = None,
    token: str = "",
) -> None:
    """:meth:`LifecycleClient.bring_up` on a client of its own (which starts listening only now)."""
    client = LifecycleClient(domain_id, enclave)
    try:
        client.bring_up(node_name, alive, timeout, enclave, token)
    finally:
        client.close()


def _state(call, states, GetState, label: str) -> str | None:
    """The node's lifecycle state label, or None if get_state did not answer."""
    answer = call(states, GetState.Request(), f"{label} (get_state)", 5.0)
    return None if answer is None else answer.current_state.label
