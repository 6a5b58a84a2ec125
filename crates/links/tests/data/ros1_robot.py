#!/usr/bin/python3
"""A stand-in robot for the ROS 1 link's tests, in rospy: it publishes states and echoes the commands it receives.

Every line it writes on stdout is one JSON object with an "event":
  md5        the MD5 sums rospy holds for the link's message types (with --md5; needs no master)
  ready      its publisher and subscriber are connected (or --no-wait)
  published  it has published its --count states
  command    a command arrived: its arrays, joint names and header stamp
State k (from 0) carries the values 10 k + i, i < --width; a JointState's header stamp is 1000 + k + 0.25 s.
With --echo, each command is answered at once by a Float64MultiArray state carrying the command's data.
It lives at most --seconds, so a test that loses it leaks nothing for long.
"""

import argparse
import json
import sys
import threading
import time

import rospy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

TYPES = {"multiarray": Float64MultiArray, "jointstate": JointState, "string": String}
OUT = threading.Lock()


def say(**event):
    with OUT:
        sys.stdout.write(json.dumps(event) + "\n")
        sys.stdout.flush()


def state(kind, k, width):
    values = [10.0 * k + i for i in range(width)]
    if kind == "multiarray":
        return Float64MultiArray(data=values)
    if kind == "jointstate":
        m = JointState(name=["j%d" % i for i in range(width)], position=values)
        m.velocity = [-v for v in values]
        m.header.stamp = rospy.Time(1000 + k, 250000000)
        return m
    return String(data="not a state %d" % k)


def wait_connected(things, deadline):
    while time.monotonic() < deadline and not rospy.is_shutdown():
        if all(t.get_num_connections() > 0 for t in things):
            return True
        time.sleep(0.01)
    return False


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--md5", action="store_true")
    p.add_argument("--node", default="stand_in_robot")
    p.add_argument("--state-topic")
    p.add_argument("--state-type", choices=sorted(TYPES), default="multiarray")
    p.add_argument("--width", type=int, default=2)
    p.add_argument("--count", type=int, default=0)
    p.add_argument("--rate", type=float, default=100.0)
    p.add_argument("--command-topic")
    p.add_argument("--command-type", choices=["multiarray", "jointstate"], default="multiarray")
    p.add_argument("--echo", action="store_true")
    p.add_argument("--no-wait", action="store_true")
    p.add_argument("--seconds", type=float, default=20.0)
    args = p.parse_args(rospy.myargv()[1:])
    if args.md5:
        say(event="md5", **{c._type: c._md5sum for c in (Float64MultiArray, JointState)})
        return
    deadline = time.monotonic() + args.seconds
    rospy.init_node(args.node, anonymous=False, disable_signals=True)
    things = []
    pub = None
    if args.state_topic:
        pub = rospy.Publisher(args.state_topic, TYPES[args.state_type], queue_size=10)
        things.append(pub)

    def on_command(m):
        event = {"event": "command", "type": m._type}
        if isinstance(m, JointState):
            event.update(name=list(m.name), position=list(m.position), velocity=list(m.velocity),
                         effort=list(m.effort), secs=m.header.stamp.secs, nsecs=m.header.stamp.nsecs)
        else:
            event.update(data=list(m.data), dims=len(m.layout.dim))
        if args.echo and pub is not None:
            pub.publish(Float64MultiArray(data=list(m.data)))
        else:
            say(**event)

    if args.command_topic:
        things.append(rospy.Subscriber(args.command_topic, TYPES[args.command_type], on_command, tcp_nodelay=True))
    if args.no_wait or wait_connected(things, deadline):
        say(event="ready")
    else:
        say(event="timeout", waiting="connections")
        return
    period = 1.0 / args.rate
    for k in range(args.count):
        pub.publish(state(args.state_type, k, args.width))
        time.sleep(period)
    if args.count:
        say(event="published", count=args.count)
    while time.monotonic() < deadline and not rospy.is_shutdown():
        time.sleep(0.05)


if __name__ == "__main__":
    main()
