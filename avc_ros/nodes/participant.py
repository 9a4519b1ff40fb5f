"""The Fast DDS participant's discovery listener, detached before the middleware destroys the participant.

Why (Fast DDS 2.14.5 of the PyPI wheels, ``src/cpp/fastdds/domain/DomainParticipantImpl.hpp``; native
stacks of a recorder that had not exited 20 s after SIGINT): ``rmw_fastrtps_shared_cpp::destroy_participant``
first calls ``DomainParticipant::set_listener(nullptr)``, whose default timeout ``std::chrono::seconds::max()``
becomes the deadline ``steady_clock::time_point::max()`` for a wait, under the participant's ``mtx_gs_``, until
no discovery callback (``MyRTPSParticipantListener``'s ``Sentry``) is running. These wheels are built for
glibc 2.28, without ``pthread_cond_clockwait``, so libstdc++ converts that steady-clock deadline to the system
clock (``system_clock::now() + (deadline - steady_clock::now())``), which overflows into the past:
``pthread_cond_timedwait`` returns at once, the steady clock says the deadline is still ahead, and the wait
loops without ever sleeping. If a discovery callback is running at that moment (a peer deleting its
endpoints as it exits: ``PDP::removeWriterProxyData`` -> ``onWriterDiscovery``), the callback then needs
``mtx_gs_`` to leave its ``Sentry``, and the spinning thread holds it nearly all the time: the callback waits,
the spin waits for the callback. Seen: the recorder's main thread running (state R) in ``set_listener`` and a
``dds.udp`` thread blocked in ``onWriterDiscovery`` on that mutex, for 20 s until it was killed; with the
callback thread held in gdb the call spun on one core, and after the callback was let go it had still not
returned 110 s later. The same wait with a finite timeout sleeps (no CPU) and returns as soon as the
callback is done.

So a node process makes that call itself, with a finite timeout, before it destroys its nodes
(:func:`release_discovery_listener`): afterwards the participant has no listener and its callback counter is
-1, no discovery callback starts any more, and rmw's own ``set_listener(nullptr)`` returns at once. What is
given up: the process's graph no longer follows discovery during its teardown (nothing in it asks).
The calls go through ctypes into the libraries the process has already loaded (``RTLD_NOLOAD``): rcl's
``rcl_node_get_rmw_handle``, rmw_fastrtps_cpp's ``get_domain_participant`` and the participant's
``set_listener(DomainParticipantListener*, std::chrono::seconds)``. With another middleware, or a library
without these symbols, nothing is done.
"""

from __future__ import annotations

import ctypes
import os

#: DomainParticipant::set_listener(DomainParticipantListener*, std::chrono::seconds) (Fast DDS 2.x and 3.x)
_SET_LISTENER = (
    "_ZN8eprosima7fastdds3dds17DomainParticipant12set_listenerEPNS1_25DomainParticipantListenerE"
    "NSt6chrono8durationIlSt5ratioILl1ELl1EEEE"
)
#: rmw_fastrtps_cpp::get_domain_participant(rmw_node_t *)
_GET_PARTICIPANT = "_ZN16rmw_fastrtps_cpp22get_domain_participantEP10rmw_node_s"

RELEASED = "released"
#: the start of the outcome where the middleware is not rmw_fastrtps_cpp (nothing to do)
OTHER_MIDDLEWARE = "not rmw_fastrtps_cpp"


def _loaded(*prefixes: str) -> ctypes.CDLL | None:
    """A library this process has loaded whose file name starts with one of ``prefixes`` (none is loaded)."""
    try:
        with open("/proc/self/maps") as maps:
            paths = {line.split(maxsplit=5)[5].strip() for line in maps if line.count(" ") >= 5 and "/" in line}
    except OSError:
        return None
    for path in sorted(paths):
        if os.path.basename(path).startswith(prefixes):
            try:
                return ctypes.CDLL(path, mode=os.RTLD_NOLOAD | os.RTLD_LAZY)
            except OSError:
                continue
    return None


def release_discovery_listener(node, timeout: int = 5) -> str:
    """Detach the discovery listener of ``node``'s participant (the process's, shared by its nodes), waiting at
    most ``timeout`` s for a running discovery callback to end; :data:`RELEASED`, or why nothing was done
    (another middleware, symbols not found, a callback still running after ``timeout`` s)."""
    from rclpy.utilities import get_rmw_implementation_identifier

    if get_rmw_implementation_identifier() != "rmw_fastrtps_cpp":
        return f"{OTHER_MIDDLEWARE} ({get_rmw_implementation_identifier()})"
    rcl = _loaded("librcl.so")
    rmw = _loaded("librmw_fastrtps_cpp.so")
    fastdds = _loaded("libfastrtps.so", "libfastdds.so")
    if rcl is None or rmw is None or fastdds is None:
        return "the middleware's libraries were not found among the loaded ones"
    try:
        rmw_handle = rcl.rcl_node_get_rmw_handle
        get_participant = getattr(rmw, _GET_PARTICIPANT)
        set_listener = getattr(fastdds, _SET_LISTENER)
    except AttributeError as e:
        return f"symbol not found: {e}"
    rmw_handle.restype, rmw_handle.argtypes = ctypes.c_void_p, [ctypes.c_void_p]
    get_participant.restype, get_participant.argtypes = ctypes.c_void_p, [ctypes.c_void_p]
    # ReturnCode_t (2.x: a class holding one uint32, returned in a register; 3.x: int32); 0 is RETCODE_OK
    set_listener.restype = ctypes.c_uint32
    set_listener.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64]
    rmw_node = rmw_handle(node.handle.pointer)
    participant = get_participant(rmw_node) if rmw_node else None
    if not participant:
        return "no Fast DDS participant for the node"
    code = set_listener(participant, None, int(timeout))  # ctypes releases the GIL meanwhile
    if code != 0:
        return f"a discovery callback was still running after {timeout} s (return code {code})"
    return RELEASED
