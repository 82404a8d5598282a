"""config/fastdds_loopback.xml: the transports DESIGN.md fixes, and the writer profiles of
ff_control's monitoring topics (their nack suppression), checked in the file and on a real
DDS hop between two processes."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
import xml.etree.ElementTree as ET

from ff_control.sensing import MONITORING_TOPICS
from support import ROOT

PROFILE = ROOT / "config" / "fastdds_loopback.xml"
NS = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
SUPPRESSION_NS = 5_000_000      # [ns] nackSupressionDuration of the monitoring writers


def _root() -> ET.Element:
    return ET.parse(PROFILE).getroot()


def _duration_ns(element: ET.Element) -> int:
    return (int(element.findtext("p:sec", "0", NS)) * 1_000_000_000
            + int(element.findtext("p:nanosec", "0", NS)))


def test_the_profile_keeps_the_transports_design_md_fixes():
    root = _root()
    transports = root.findall("p:transport_descriptors/p:transport_descriptor", NS)
    assert [t.findtext("p:type", None, NS) for t in transports] == ["UDPv4"]
    assert [a.text for a in transports[0].findall("p:interfaceWhiteList/p:address", NS)] \
        == ["127.0.0.1"]
    participants = root.findall("p:participant", NS)
    assert len(participants) == 1 and participants[0].get("is_default_profile") == "true"
    rtps = participants[0].find("p:rtps", NS)
    assert rtps.findtext("p:useBuiltinTransports", None, NS) == "false"
    peers = rtps.findall("p:builtin/p:initialPeersList/p:locator/p:udpv4/p:address", NS)
    assert [p.text for p in peers] == ["127.0.0.1"]
    # No default writer or reader profile: the monitoring writers' settings reach no other
    # writer of the cell (the bridge's, the action and service endpoints).
    for kind in ("data_writer", "data_reader", "publisher", "subscriber"):
        assert all(e.get("is_default_profile") != "true" for e in root.findall(f"p:{kind}", NS))


def test_each_monitoring_topic_has_a_writer_profile_that_suppresses_nacks_for_5_ms():
    writers = {e.get("profile_name"): e for e in _root().findall("p:data_writer", NS)}
    for topic in MONITORING_TOPICS:
        assert topic in writers, f"no data_writer profile named {topic}: {sorted(writers)}"
        times = writers[topic].find("p:times", NS)
        assert _duration_ns(times.find("p:nackSupressionDuration", NS)) == SUPPRESSION_NS
        # Only the writer times: rmw sets history, depth, reliability, durability and the
        # publish mode from ROS QoS anyway, and a qos block here would only mislead.
        assert [child.tag.split("}")[1] for child in writers[topic]] == ["times"]


# The writer in a process of its own (a reader in the same process is served without the
# network, and without the writer's per-reader timers): it publishes ``count`` samples on
# the topic at 1 kHz once its reader matched and prints its Fast DDS event thread's wake-ups.
WRITER = r"""
import glob, json, os, sys, time
import rclpy
from geometry_msgs.msg import WrenchStamped
from ff_cdr import WrenchStampedPacker

def event_thread_wakeups():
    total = 0
    for task in glob.glob(f"/proc/{os.getpid()}/task/*"):
        try:
            if not open(task + "/comm").read().startswith("dds.ev"):
                continue
            for line in open(task + "/status"):
                if line.startswith("voluntary_ctxt_switches"):
                    total += int(line.split()[1])
        except OSError:
            pass
    return total

topic, count = sys.argv[1], int(sys.argv[2])
rclpy.init()
node = rclpy.create_node("fastdds_profile_writer")
pub = node.create_publisher(WrenchStamped, topic, 10)       # as ff_control.sensing's
deadline = time.monotonic() + 20.0
while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
    time.sleep(0.01)
time.sleep(0.5)
pack = WrenchStampedPacker("base_link")
before = event_thread_wakeups()
for i in range(count):
    pub.publish(pack.pack(time.time_ns(), (float(i), 0.0, 0.0, 0.0, 0.0, 0.0)))
    time.sleep(0.001)
after = event_thread_wakeups()
time.sleep(1.0)     # the last samples' repairs, if any
print(json.dumps({"matched": pub.get_subscription_count(), "wakeups": after - before}))
node.destroy_node()
rclpy.shutdown()
"""


def _zero_suppression_profile(path) -> None:
    """The repo's profile with the monitoring writers' nackSupressionDuration at Fast DDS's
    default (0) and nothing else changed: the reference the test compares with."""
    ET.register_namespace("", NS["p"])       # Fast DDS's parser reads no namespace prefixes
    tree = ET.parse(PROFILE)
    for duration in tree.getroot().iterfind("p:data_writer/p:times/p:nackSupressionDuration",
                                            NS):
        for field in duration:
            field.text = "0"
    tree.write(path, encoding="UTF-8", xml_declaration=True)


def _writer_wakeups(topic: str, count: int, profile, rclpy_context) -> tuple[dict, int]:
    """Run WRITER with ``profile`` against a reliable reader here; its result and the
    samples the reader got."""
    import os

    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import SingleThreadedExecutor

    node = rclpy.create_node("fastdds_profile_reader", context=rclpy_context)
    received = []
    node.create_subscription(WrenchStamped, topic, lambda msg: received.append(msg), 10)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    env = dict(os.environ, FASTRTPS_DEFAULT_PROFILES_FILE=str(profile),
               FASTDDS_DEFAULT_PROFILES_FILE=str(profile))
    try:
        out = subprocess.run([sys.executable, "-c", WRITER, topic, str(count)], env=env,
                             capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert out.returncode == 0, out.stderr[-2000:]
        result = json.loads(out.stdout.strip().splitlines()[-1])
        time.sleep(0.2)
    finally:
        stop.set()
        spinner.join(5.0)
        executor.remove_node(node)
        executor.shutdown()
        node.destroy_node()
    return result, len(received)


def test_a_reliable_reader_of_a_monitoring_topic_wakes_the_writers_event_thread_rarely(
        rclpy_context, ros_domain_id, tmp_path):
    """With Fast DDS's default nackSupressionDuration (0) every sample sent to a reliable
    reader arms a zero-delay timer on the writer's event thread (measured: 3-4 wake-ups per
    sample, its lock contended with the publishing thread's); with the profile's 5 ms it
    fires at most once per 5 ms. Compared with the same profile at 0 (no timing assert)."""
    topic, count = MONITORING_TOPICS[1], 1000
    reference = tmp_path / "zero_suppression.xml"
    _zero_suppression_profile(reference)
    zero, zero_received = _writer_wakeups(topic, count, reference, rclpy_context)
    ours, ours_received = _writer_wakeups(topic, count, PROFILE, rclpy_context)
    assert zero["matched"] == 1 and ours["matched"] == 1
    assert zero_received and ours_received, "a reliable reader matched but got nothing"
    assert ours["wakeups"] < 0.5 * zero["wakeups"], (
        f"the writer's event thread woke {ours['wakeups']} times for {count} samples to one "
        f"reliable reader with the profile, {zero['wakeups']} with its suppression at 0")
