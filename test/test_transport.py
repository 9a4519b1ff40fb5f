"""The off-loop processes' Fast DDS profile (avc_ros/net/transport.py): when it applies, and what it allows."""

from __future__ import annotations

import xml.etree.ElementTree as ET

from avc_ros.net.transport import off_loop_environment

NS = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}


def test_the_profile_applies_only_to_discovery_on_this_machine_without_a_profile_of_the_user(tmp_path):
    local = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    shm = off_loop_environment(
        local, tmp_path, "shm"
    )  # --off-loop-transport shm: shared memory, its frozen-reader check off
    assert shm["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    assert "<type>SHM</type>" in (tmp_path / "fastdds_off_loop.xml").read_text()
    env = off_loop_environment(local, tmp_path)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"  # rmw_fastrtps would add shared memory back
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(tmp_path / "fastdds_off_loop.xml")
    assert off_loop_environment({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}, tmp_path) == {}  # across hosts
    assert off_loop_environment({**local, "FASTRTPS_DEFAULT_PROFILES_FILE": "/x.xml"}, tmp_path) == {}
    assert off_loop_environment({**local, "RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}, tmp_path) == {}


def test_the_profile_is_udp_on_loopback_only(tmp_path):
    """One UDPv4 transport whitelisted to 127.0.0.1, the built-in transports (shared memory) off, every locator
    and the only initial peer on 127.0.0.1, and no multicast locator."""
    path = off_loop_environment({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}, tmp_path)
    root = ET.parse(path["FASTRTPS_DEFAULT_PROFILES_FILE"]).getroot()
    transports = root.findall(".//f:transport_descriptor", NS)
    assert [t.find("f:type", NS).text for t in transports] == ["UDPv4"]
    assert [a.text for a in transports[0].findall("f:interfaceWhiteList/f:address", NS)] == ["127.0.0.1"]
    (participant,) = root.findall(".//f:participant", NS)
    assert participant.get("is_default_profile") == "true"
    assert participant.find("f:rtps/f:useBuiltinTransports", NS).text == "false"
    addresses = [a.text for a in participant.findall(".//f:locator/f:udpv4/f:address", NS)]
    assert addresses and set(addresses) == {"127.0.0.1"}
    assert not root.findall(".//f:metatrafficMulticastLocatorList", NS)
    assert not root.findall(".//f:defaultMulticastLocatorList", NS)


def test_the_shm_profile_keeps_shared_memory_without_the_frozen_reader_check_and_udp_on_loopback(tmp_path):
    """Shared memory (healthy_check_timeout_ms at its largest, so no writer rebuilds a frozen reader's port
    inside its publish) and one UDPv4 transport whitelisted to 127.0.0.1; no default unicast locator of its own
    (user data gets shared memory's too), the metatraffic locator and the only initial peer on 127.0.0.1, no
    multicast."""
    path = off_loop_environment({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}, tmp_path, "shm")
    root = ET.parse(path["FASTRTPS_DEFAULT_PROFILES_FILE"]).getroot()
    transports = root.findall(".//f:transport_descriptor", NS)
    assert [t.find("f:type", NS).text for t in transports] == ["SHM", "UDPv4"]
    assert transports[0].find("f:healthy_check_timeout_ms", NS).text == str(2**32 - 1)
    assert [a.text for a in transports[1].findall("f:interfaceWhiteList/f:address", NS)] == ["127.0.0.1"]
    (participant,) = root.findall(".//f:participant", NS)
    used = [t.text for t in participant.findall("f:rtps/f:userTransports/f:transport_id", NS)]
    assert used == [t.find("f:transport_id", NS).text for t in transports]
    assert participant.find("f:rtps/f:useBuiltinTransports", NS).text == "false"
    assert not participant.findall("f:rtps/f:defaultUnicastLocatorList", NS)
    addresses = [a.text for a in participant.findall(".//f:locator/f:udpv4/f:address", NS)]
    assert addresses and set(addresses) == {"127.0.0.1"}
    assert not root.findall(".//f:metatrafficMulticastLocatorList", NS)
    assert not root.findall(".//f:defaultMulticastLocatorList", NS)


def test_the_loop_publishes_asynchronously_in_lockstep_only_and_never_against_the_user_s_choice():
    from avc_ros.net.transport import loop_environment

    assert loop_environment({}, lockstep=True) == {"RMW_FASTRTPS_PUBLICATION_MODE": "ASYNCHRONOUS"}
    assert loop_environment({}, lockstep=False) == {}  # real time: the publisher's lock would be shared
    assert loop_environment({"RMW_FASTRTPS_PUBLICATION_MODE": "SYNCHRONOUS"}, lockstep=True) == {}
    assert loop_environment({"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}, lockstep=True) == {}


def test_auto_is_udp_in_realtime_and_shared_memory_in_lockstep():
    """--off-loop-transport auto (the default): a frozen reader must not hold a realtime loop back (UDP), and a
    lockstep burst must not overflow a best-effort reader's socket buffer (shared memory)."""
    from avc_ros.app.cli import build_parser
    from avc_ros.net.transport import resolve_transport

    assert resolve_transport("auto", lockstep=False) == "udp"
    assert resolve_transport("auto", lockstep=True) == "shm"
    assert [resolve_transport(t, lockstep) for t in ("udp", "shm") for lockstep in (False, True)] == ["udp"] * 2 + [
        "shm"
    ] * 2
    assert build_parser().parse_args(["run"]).off_loop_transport == "auto"
