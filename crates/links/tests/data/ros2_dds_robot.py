"""A stand-in for a ROS 2 robot, speaking DDS through Eclipse Cyclone DDS (the `cyclonedds` package, the same
middleware as ROS 2's rmw_cyclonedds_cpp), for moldy-links' ROS 2 tests.

The ROS 2 message types are declared here the way ROS 2 maps them onto DDS: topic `rt/<name>`, type
`<pkg>::msg::dds_::<Type>_`, plain CDR (XCDR1). Discovery stays on this host: unicast to 127.0.0.1 only, no
multicast.

Usage: ros2_dds_robot.py DOMAIN_ID. Requests come on stdin, one JSON object a line; reports go to stdout, one JSON
object a line:
  {"op": "subscribe", "topic": "/grub/cmd", "type": "std_msgs/msg/Float64MultiArray"}
      -> {"subscribed": "/grub/cmd"}, then {"topic": ..., "type": ..., "data": [...]} (or "stamp", "name",
         "position", "velocity", "effort" for a JointState) for every message received
  {"op": "publish", "topic": "/grub/state", "type": ..., "messages": [{"data": [...]}, ...]}
      -> waits (up to 10 s) until a reader of the topic matched, writes them all, then {"published": n}
         (or {"error": "..."})
  {"op": "quit"}
The first line out is {"ready": true}. The script ends by itself after 120 s.
"""

import json
import os
import sys
import threading
import time
from dataclasses import dataclass

DOMAIN = int(sys.argv[1])
# Before cyclonedds is imported: it reads its configuration when it loads.
os.environ["CYCLONEDDS_URI"] = (
    "<CycloneDDS><Domain id='any'><General><Interfaces><NetworkInterface address='127.0.0.1'/></Interfaces>"
    "<AllowMulticast>false</AllowMulticast></General><Discovery><ParticipantIndex>auto</ParticipantIndex>"
    "<MaxAutoParticipantIndex>30</MaxAutoParticipantIndex><Peers><Peer address='127.0.0.1'/></Peers>"
    "</Discovery></Domain></CycloneDDS>"
)

from cyclonedds.core import Listener, Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.idl.types import float64, int32, sequence, uint32  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402


@dataclass
class MultiArrayDimension(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayDimension_"):
    label: str
    size: uint32
    stride: uint32


@dataclass
class MultiArrayLayout(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayLayout_"):
    dim: sequence[MultiArrayDimension]
    data_offset: uint32


@dataclass
class Float64MultiArray(IdlStruct, typename="std_msgs::msg::dds_::Float64MultiArray_"):
    layout: MultiArrayLayout
    data: sequence[float64]


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header
    name: sequence[str]
    position: sequence[float64]
    velocity: sequence[float64]
    effort: sequence[float64]


TYPES = {"std_msgs/msg/Float64MultiArray": Float64MultiArray, "sensor_msgs/msg/JointState": JointState}
# ROS 2's default QoS (reliable, volatile, keep last 10), in plain CDR as ROS 2 writes it.
QOS = Qos(
    Policy.Reliability.Reliable(max_blocking_time=duration(seconds=1)),
    Policy.Durability.Volatile,
    Policy.History.KeepLast(10),
    Policy.DataRepresentation(use_cdrv0_representation=True),
)

out_lock = threading.Lock()


def report(obj):
    with out_lock:
        sys.stdout.write(json.dumps(obj) + "\n")
        sys.stdout.flush()


def to_msg(kind, m):
    if kind is Float64MultiArray:
        return Float64MultiArray(MultiArrayLayout([], 0), list(m.get("data", [])))
    stamp = float(m.get("stamp", 0.0))
    sec = int(stamp)
    return JointState(
        Header(Time(sec, int(round((stamp - sec) * 1e9))), "base"),
        list(m.get("name", [])),
        list(m.get("position", [])),
        list(m.get("velocity", [])),
        list(m.get("effort", [])),
    )


def from_msg(msg):
    if isinstance(msg, Float64MultiArray):
        return {"data": list(msg.data)}
    return {
        "stamp": msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9,
        "name": list(msg.name),
        "position": list(msg.position),
        "velocity": list(msg.velocity),
        "effort": list(msg.effort),
    }


participant = DomainParticipant(DOMAIN)
topics, writers, readers = {}, {}, []


def topic(name, type_name):
    if name not in topics:
        topics[name] = Topic(participant, "rt" + name, TYPES[type_name], qos=QOS)
    return topics[name]


class Echo(Listener):
    def __init__(self, name, type_name):
        super().__init__()
        self.name, self.type_name = name, type_name

    def on_data_available(self, reader):
        for msg in reader.take(N=100):
            report({"topic": self.name, "type": self.type_name, **from_msg(msg)})


def main():
    threading.Timer(120.0, lambda: os._exit(3)).start()
    report({"ready": True})
    for line in sys.stdin:
        req = json.loads(line)
        op = req.get("op")
        if op == "quit":
            break
        if op == "subscribe":
            t = topic(req["topic"], req["type"])
            readers.append(DataReader(participant, t, qos=QOS, listener=Echo(req["topic"], req["type"])))
            report({"subscribed": req["topic"]})
        elif op == "publish":
            kind = TYPES[req["type"]]
            if req["topic"] not in writers:
                writers[req["topic"]] = DataWriter(participant, topic(req["topic"], req["type"]), qos=QOS)
            w = writers[req["topic"]]
            deadline = time.monotonic() + 10.0
            while w.get_publication_matched_status().current_count == 0 and time.monotonic() < deadline:
                time.sleep(0.005)
            if w.get_publication_matched_status().current_count == 0:
                report({"error": f"no reader of {req['topic']} matched within 10 s"})
                continue
            for m in req["messages"]:
                w.write(to_msg(kind, m))
            report({"published": len(req["messages"])})
    os._exit(0)


main()
