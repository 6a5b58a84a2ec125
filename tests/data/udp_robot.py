#!/usr/bin/env python3
"""A robot stand-in for the CLI tests of `moldy live`: the UDP datagrams of crates/links/src/udp.rs, from scratch.

Every 10 ms it sends moldy a state (the same values each time) and records every command moldy sends back, one CSV
line per command to --commands, flushed as it comes. After the --after-th command it misbehaves as --fault says:

  silence  sends no more states (moldy's watchdog finds the state stale);
  bounds   sends states whose last value is --wild (outside the declared bounds);
  length   sends states of one value fewer than declared (a malformed datagram).

It exits once no command came for --linger seconds after the fault, or after --limit seconds whatever happens.
Datagram layout (little-endian): magic `MLDY`, version 1, kind (1 state, 2 command), n (u16), sequence (u64),
stamp (f64, s), then n f64 values: struct `<4sBBHQd` + n doubles.
"""

import argparse
import socket
import struct
import time

HEADER = struct.Struct("<4sBBHQd")
STATE, COMMAND = 1, 2


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--bind", type=int, required=True, help="the robot's port on 127.0.0.1")
    p.add_argument("--controller", type=int, required=True, help="moldy's listen port on 127.0.0.1")
    p.add_argument("--state", type=float, nargs="+", required=True)
    p.add_argument("--fault", choices=["silence", "bounds", "length"], required=True)
    p.add_argument("--after", type=int, default=20, help="commands received before the fault")
    p.add_argument("--wild", type=float, default=5.0)
    p.add_argument("--commands", required=True, help="file to write the received commands to")
    p.add_argument("--linger", type=float, default=1.0)
    p.add_argument("--limit", type=float, default=20.0)
    args = p.parse_args()

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", args.bind))
    sock.setblocking(False)
    moldy = ("127.0.0.1", args.controller)
    start = time.monotonic()
    seq, received, faulted_at, last_command = 0, 0, None, None
    with open(args.commands, "w") as out:
        for k in range(int(args.limit / 0.01)):
            now = time.monotonic()
            if faulted_at is not None and now - (last_command or faulted_at) > args.linger:
                break
            values = list(args.state)
            if faulted_at is not None and args.fault == "bounds":
                values[-1] = args.wild
            if faulted_at is not None and args.fault == "length":
                values = values[:-1]
            if faulted_at is None or args.fault != "silence":
                seq += 1
                datagram = HEADER.pack(b"MLDY", 1, STATE, len(values), seq, time.time()) + struct.pack(
                    "<%dd" % len(values), *values
                )
                try:
                    sock.sendto(datagram, moldy)
                except ConnectionRefusedError:
                    pass  # moldy is not listening yet
            while True:
                try:
                    data, _ = sock.recvfrom(65536)
                except (BlockingIOError, ConnectionRefusedError):
                    break
                magic, version, kind, n, _, _ = HEADER.unpack_from(data)
                if magic != b"MLDY" or version != 1 or kind != COMMAND or len(data) != HEADER.size + 8 * n:
                    out.write("malformed\n")
                    continue
                command = struct.unpack_from("<%dd" % n, data, HEADER.size)
                out.write(",".join(repr(v) for v in command) + "\n")
                out.flush()
                received += 1
                last_command = time.monotonic()
                if faulted_at is None and received >= args.after:
                    faulted_at = last_command
            time.sleep(max(0.0, start + (k + 1) * 0.01 - time.monotonic()))


if __name__ == "__main__":
    main()
