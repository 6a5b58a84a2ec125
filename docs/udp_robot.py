#!/usr/bin/env python3
"""A robot's side of moldy's UDP link (`live.link: {kind: udp}`): send states, apply commands.

Replace read_sensors() and apply() with your robot's I/O. Run: udp_robot.py [MOLDY_PORT ROBOT_PORT SECONDS].
"""
import socket
import struct
import sys
import time

HEADER = struct.Struct("<4sBBHQd")  # magic, version, kind (1 state, 2 command), n, sequence, stamp
STATE, COMMAND = 1, 2
moldy_port, robot_port, seconds = (int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])) if len(sys.argv) > 3 \
    else (47000, 47001, float("inf"))


def read_sensors():
    """The spec's states, in its order (here: a robot at rest)."""
    return [0.0, 0.0]


def apply(command):
    """The spec's inputs, in its order (here: printed)."""
    print(" ".join(f"{v:.6g}" for v in command), flush=True)


sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.bind(("127.0.0.1", robot_port))
sock.setblocking(False)
seq, start = 0, time.monotonic()
while time.monotonic() - start < seconds:
    state = read_sensors()
    seq += 1
    header = HEADER.pack(b"MLDY", 1, STATE, len(state), seq, time.time())
    sock.sendto(header + struct.pack(f"<{len(state)}d", *state), ("127.0.0.1", moldy_port))
    while True:
        try:
            data = sock.recv(65536)
        except (BlockingIOError, ConnectionRefusedError):
            break
        magic, version, kind, n, _, _ = HEADER.unpack_from(data)
        if magic == b"MLDY" and version == 1 and kind == COMMAND:
            apply(struct.unpack_from(f"<{n}d", data, HEADER.size))
    time.sleep(0.01)
