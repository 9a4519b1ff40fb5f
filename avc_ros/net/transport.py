"""The off-loop processes' transport: UDP over loopback only, so that a stalled reader cannot hold the loop back.

With ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` rmw_fastrtps gives every
participant Fast DDS's shared-memory transport (and UDP). A reader in another
process then receives through shared-memory buffers of the *writer's* segment,
which stay in use until the reader takes them. A recorder that stops (SIGSTOP,
measured on a quiet 2-core machine: four 3 s stalls of an 8 s real-time run)
left the plant's writers waiting for free buffers: the loop process fell to
12-24 % CPU, blocked, and 2628 and 5419 samples went out at zero force in two of
the four runs (129 and 18 in the others). Over UDP a frozen reader costs the
writer a datagram the kernel drops: in five runs with this profile the loop kept
running (70-89 % CPU during the stall) and 37-233 samples were at zero force.
The recorder catches up from the publishers' history, and the bag says what it
missed.

That used to have a price on the loop's side in normal operation (two 20 s real-time runs each way at normal
scheduling: latency p50 0.29-0.30 ms and 3.6-12 % late commands over UDP, against 0.24-0.25 ms and 1.9-2.4 %
over shared memory). With SCHED_FIFO, the real-time default since, it has none that a measurement separates
(``bench/offloop_bench.py``, 4 interleaved 20 s runs each way: p50 0.071 against 0.073 ms, late commands
0.013-0.137 % against 0.027-0.119 %), while over shared memory a recorder frozen for 3 s held the loop back
in 3 of 10 runs (for 4.4 s once, and for about 26 s twice, when the run failed). So UDP is the default in
real time (``avc run --off-loop-transport auto``, :func:`resolve_transport`; ``udp`` and ``shm`` choose one for
both modes);
it applies when discovery is on this machine and the user has no Fast DDS
profile of their own. (A recorder whose Python thread is only slow, the whole
process not frozen, should not pin the buffers: Fast DDS's receive thread goes on
taking the samples into the reader's history, 10,000 per topic; this was not
measured.) The profile keeps every socket on 127.0.0.1: unicast locators on loopback, loopback as the only initial peer
(``maxInitialPeersRange`` 32, as rmw_fastrtps sets for LOCALHOST), no
multicast; ``ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT`` makes rmw_fastrtps
use the profile as it is (for LOCALHOST it would add shared memory again).

Why the loop blocked over shared memory (Fast DDS 2.14.5, ``src/cpp/rtps/transport/shared_mem/``; native stacks
of the loop and the identifier taken while the loop was blocked): the watchdog thread of every process that
has the recorder's port open (``SharedMemGlobal::Port::WatchTask::run``) finds, after the port's
``healthy_check_timeout_ms`` (1000 by default), that the frozen recorder's listener counter has not moved ("Counter
is frozen => this listener is blocked!!!") and marks the port ``is_port_ok = false``. The next message to the
recorder then rebuilds the port inside the publisher's ``write``: ``SharedMemTransport::push_discard`` ->
``SharedMemManager::Port::try_push`` -> ``regenerate_port`` and again ``find_port`` ->
``SharedMemGlobal::open_port_internal``, which takes the port's interprocess named mutex
(``open_or_create_and_lock_named_mutex``, a 20 s timed lock), runs ``healthy_check`` (sleeping up to the timeout)
and removes and re-creates the segment. The loop and the identifier both do this for the same port; the stacks
show the loop's plant and controller in ``semaphore_timed_wait`` on that mutex, and the identifier holding it
while its ``~Port`` (the old port released inside ``open_port_internal``) waits for the same, non-recursive
mutex. So the loop waits for seconds in ``Publisher.publish``. Neither the writer's segment nor its history
waits for a reader: ``Segment::alloc_buffer`` ignores its ``max_blocking_time_point`` and takes back buffers
that no listener is processing, and a full port queue drops the message ("Port full. Buffer dropped").

With ``--off-loop-transport shm`` the off-loop processes keep shared memory with a profile
(:data:`SHM_PROFILE`) that sets ``healthy_check_timeout_ms`` of their own transport to its largest value: the
port a reader creates carries the reader's timeout, and the watchdogs never declare it blocked, so no writer
rebuilds it. A frozen recorder then costs a writer what a full queue costs: dropped messages, which the
reliable writers resend from their history when it wakes. What is given up: a reader process that hangs
without dying is no longer detected by the writers' watchdogs (one that dies is still found, by its port's
lock, when a port is opened). The loop's and the identifier's own ports keep the default check.

What shared memory cannot avoid: a writer's ``Port::try_push`` locks the reader port's ``empty_cv_mutex`` and its
notify the condition's ``semaphore_lists_mutex_``, interprocess mutexes in the reader's segment that the reader's
listener takes in ``wait_pop``. A reader stopped while it holds one blocks every writer to it until it runs again
(seen in 1 of 9 stalled runs with this check off in every process, the loop stopped for exactly the 3 s of
the stall). Only ``--off-loop-transport udp`` takes the recorder off shared memory altogether.
"""

from __future__ import annotations

from pathlib import Path

#: the Fast DDS participant profile of the off-loop processes (Fast DDS 2.14 XML profiles)
#: Fast DDS's largest ``healthy_check_timeout_ms`` (uint32 ms, 49 days): the frozen-listener check never fires
SHM_HEALTHY_CHECK_OFF_MS = 2**32 - 1

_LOOPBACK = "<locator><udpv4><address>127.0.0.1</address></udpv4></locator>"


def _profile(shared_memory: bool) -> str:
    """The off-loop participant profile: UDP on loopback only, no multicast, and with ``shared_memory`` also shared
    memory whose ports are never declared blocked. Without shared memory the participant's own default unicast
    locator is loopback; with it there is none, so that user data gets every transport's (shared memory's too)."""
    what = (
        "shared memory with the frozen-listener check off, and UDP over loopback only, no multicast"
        if shared_memory
        else "UDP over loopback only, no shared memory, no multicast"
    )
    shm = (
        "      <transport_descriptor>\n"
        "        <transport_id>avc_shm</transport_id>\n"
        "        <type>SHM</type>\n"
        f"        <healthy_check_timeout_ms>{SHM_HEALTHY_CHECK_OFF_MS}</healthy_check_timeout_ms>\n"
        "      </transport_descriptor>\n"
        if shared_memory
        else ""
    )
    users = "<transport_id>avc_shm</transport_id>" if shared_memory else ""
    unicast = (
        ""
        if shared_memory
        else f"        <defaultUnicastLocatorList>\n          {_LOOPBACK}\n        </defaultUnicastLocatorList>\n"
    )
    return f"""<?xml version="1.0" encoding="UTF-8" ?>
<!-- written by avc_ros (avc_ros/net/transport.py): {what} -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
{shm}      <transport_descriptor>
        <transport_id>avc_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="avc_off_loop" is_default_profile="true">
      <rtps>
        <userTransports>{users}<transport_id>avc_udp_loopback</transport_id></userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
{unicast}        <builtin>
          <metatrafficUnicastLocatorList>
            {_LOOPBACK}
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            {_LOOPBACK}
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


#: ``--off-loop-transport udp``: UDP over loopback only, no shared memory, no multicast
LOOPBACK_UDP_PROFILE = _profile(shared_memory=False)
#: ``--off-loop-transport shm``: shared memory whose ports are never declared blocked, and UDP on
#: loopback (discovery, and what shared memory cannot carry), as rmw_fastrtps's LOCALHOST gives them
SHM_PROFILE = _profile(shared_memory=True)

#: the processes that get the profile: they read the loop's topics and are not on its critical path
OFF_LOOP = ("recorder_node", "live_node")
#: ``avc run --off-loop-transport``: shared memory (rmw_fastrtps's LOCALHOST default) or UDP on loopback
TRANSPORTS = ("shm", "udp")
#: ``--off-loop-transport auto`` (the default): UDP in real time, where a frozen reader must not hold the loop
#: back; shared memory in lockstep, where no deadline can be missed and the loop's bursts (about 10,000 samples/s
#: on five topics) overflow a best-effort reader's UDP socket buffer (a 0.5 s lockstep run with a busy loop on one
#: core: the live node missed 26-103 of 566 states over UDP in 3 of 4 runs, none over shared memory)
AUTO = "auto"


def resolve_transport(transport: str, lockstep: bool) -> str:
    """The off-loop transport ``transport`` (one of :data:`TRANSPORTS` or :data:`AUTO`) stands for in a run."""
    if transport == AUTO:
        return "shm" if lockstep else "udp"
    return transport


def _fastrtps(env: dict) -> bool:
    """The run's middleware is Fast DDS (rmw_fastrtps_cpp, the default), which the profiles are for."""
    return env.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") == "rmw_fastrtps_cpp"


def off_loop_environment(env: dict, directory: Path, transport: str = "udp") -> dict:
    """The environment changes for an off-loop process, given the run's environment ``env``: the profile of
    ``transport`` (udp: :data:`LOOPBACK_UDP_PROFILE`, shm: :data:`SHM_PROFILE`; written into ``directory``) when
    discovery is on this machine and no Fast DDS profile is set; else none."""
    if transport not in TRANSPORTS:
        raise ValueError(f"off-loop transport {transport!r}: expected one of {', '.join(TRANSPORTS)}")
    if env.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST" or env.get("FASTRTPS_DEFAULT_PROFILES_FILE"):
        return {}
    if not _fastrtps(env):
        return {}
    path = Path(directory) / "fastdds_off_loop.xml"
    path.write_text(SHM_PROFILE if transport == "shm" else LOOPBACK_UDP_PROFILE)
    return {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT", "FASTRTPS_DEFAULT_PROFILES_FILE": str(path)}


def loop_environment(env: dict, lockstep: bool) -> dict:
    """The environment changes for the loop's process: in lockstep, Fast DDS's asynchronous publication mode
    (unless the user chose a mode or another middleware). In lockstep the pace is the loop's CPU, and 44 % of
    it went to delivering each message to the recorder inside ``publish``; asynchronously a middleware thread
    does that on the other core. Five interleaved pairs of 20 s composed runs: 4.27x real time synchronous,
    4.97x asynchronous (medians), the recording complete and the run equal to ``avc sim`` either way. Not in
    real time: there the publisher's lock, shared with that thread, gave a p90 of 0.8-1.1 ms per publish."""
    if not lockstep or env.get("RMW_FASTRTPS_PUBLICATION_MODE") or not _fastrtps(env):
        return {}
    return {"RMW_FASTRTPS_PUBLICATION_MODE": "ASYNCHRONOUS"}
