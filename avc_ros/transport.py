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
running (70-89 % CPU during the stall) and 37-233 samples were at zero force;
without a stall it lost nothing and was as fast as before (late 3.4 % against
3.5 %). The recorder catches up from the publishers' history, and the bag says
what it missed.

``avc run`` starts the recorder and the live node with this participant
profile (:func:`off_loop_environment`) when discovery is on this machine and
the user has no Fast DDS profile of their own. The profile keeps every socket
on 127.0.0.1: unicast locators on loopback, loopback as the only initial peer
(``maxInitialPeersRange`` 32, as rmw_fastrtps sets for LOCALHOST), no
multicast; ``ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT`` makes rmw_fastrtps
use the profile as it is (for LOCALHOST it would add shared memory again).
"""

from __future__ import annotations

from pathlib import Path

#: the Fast DDS participant profile of the off-loop processes (Fast DDS 2.14 XML profiles)
LOOPBACK_UDP_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<!-- written by avc_ros (avc_ros/transport.py): UDP over loopback only, no shared memory, no multicast -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>avc_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="avc_off_loop" is_default_profile="true">
      <rtps>
        <userTransports><transport_id>avc_udp_loopback</transport_id></userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <defaultUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </defaultUnicastLocatorList>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
"""

#: the processes that get the profile: they read the loop's topics and are not on its critical path
OFF_LOOP = ("recorder_node", "live_node")


def off_loop_environment(env: dict, directory: Path) -> dict:
    """The environment changes for an off-loop process, given the run's environment ``env``: the profile
    (written into ``directory``) when discovery is on this machine and no Fast DDS profile is set, else none."""
    if env.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST" or env.get("FASTRTPS_DEFAULT_PROFILES_FILE"):
        return {}
    if env.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") != "rmw_fastrtps_cpp":
        return {}
    path = Path(directory) / "fastdds_off_loop.xml"
    path.write_text(LOOPBACK_UDP_PROFILE)
    return {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT", "FASTRTPS_DEFAULT_PROFILES_FILE": str(path)}
