#!/usr/bin/env python3
"""Writes the bag fixtures of the `moldy-recordings` readers into tests/data/readers/.

The fixtures come from an independent writer, the `rosbags` package, so the Rust readers are checked against files
they did not write themselves:

  ros1.bag             ROS 1 bag (lz4 chunks): /array std_msgs/Float64MultiArray (two connections, as from two
                       publishers), /joint_states sensor_msgs/JointState,
                       /arm rad_msgs/BellowsArmState (a custom type, registered from its .msg text below)
  ros2.mcap            the same topics and values as a ROS 2 MCAP bag (zstd chunks, CDR little-endian)
  ros1-in-mcap.mcap    /arm and /joint_states with ROS 1 encoding inside MCAP (schema encoding ros1msg), plus
                       /arm_be: the custom type as big-endian CDR. Unchunked and without a summary section.
  backwards.bag        /x std_msgs/Float64 whose receive times go 1, 2, 2 (a repeat), 3, 2.5 (backwards)
  nan.mcap             /x std_msgs/msg/Float64 with a NaN at its fourth message
  problems.mcap        channels a reader must refuse: /raw (no schema), /empty (empty schema), /broken (a definition
                       naming an undefined type), /json (JSON encoding), /short (messages shorter than their type)
  truncated.bag        ros1.bag cut at 60 %
  truncated.mcap       ros2.mcap cut at 60 %

rosbags writes the ROS 1 and ROS 2 bags (containers and payloads) and all payloads elsewhere. It cannot write an MCAP
channel without a schema, nor one with ROS 1 encoding, so ros1-in-mcap.mcap and problems.mcap are assembled here
record by record from the MCAP specification (https://mcap.dev/spec) around payloads that rosbags serialized.

Every value is a function of the message index k, so the Rust tests (crates/recordings/tests/bag.rs) recompute them:
see the `value` functions below, mirrored in that file.

Install and run, from the repository root:

  pip install rosbags          # 0.11 was used; the repository's .venv has it
  python3 tests/data/make-reader-bags.py
"""

from __future__ import annotations

import math
import shutil
import struct
import tempfile
from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

OUT = Path(__file__).resolve().parent / 'readers'

T0 = 1_700_000_000 * 10**9  # receive time of the first message, ns (Unix time)
N_ARRAY = 200
N_JOINTS = 200
N_ARM = 60

# The custom type as a lab would write it, comments, constants and a default value included. The ROS 1 text uses
# ROS 1 spellings (bare `Header`, unqualified same-package types); the ROS 2 text the ROS 2 ones.
ARM_ROS1 = """\
# State of one bellows arm, published by the arm's controller.
Header header
uint8 MODE_IDLE=0      # constants are not fields
uint8 MODE_RUN = 1
uint8 mode
string name            # varies in length, so what follows is not at a fixed offset
Joint[] joints
float32[3] pressure    # bellows pressures, kPa
int16 count
float64 gain
Segment[2] segments
int64 ticks
bool ok
uint16[] raw
"""
ARM_ROS2 = ARM_ROS1.replace('Header header', 'std_msgs/Header header').replace(
    'Joint[] joints', 'rad_msgs/msg/Joint[] joints'
).replace('Segment[2] segments', 'rad_msgs/Segment[2] segments').replace('int16 count', 'int16 count -7')
JOINT = """\
string label
uint8 flags
float64 angle
int32[2] limits
"""
SEGMENT = """\
uint8 id
float64 length
float32 pressure_1
float32 pressure_2
"""
HEADER_ROS1 = 'uint32 seq\ntime stamp\nstring frame_id\n'
HEADER_ROS2 = 'builtin_interfaces/Time stamp\nstring frame_id\n'
TIME_ROS2 = 'int32 sec\nuint32 nanosec\n'
SEP = '=' * 80 + '\n'


def arm_definition(ros: int) -> str:
    """The full definition text a recorder stores: the type, then each type it uses after a separator."""
    if ros == 1:
        parts = [ARM_ROS1, f'MSG: std_msgs/Header\n{HEADER_ROS1}', f'MSG: rad_msgs/Joint\n{JOINT}',
                 f'MSG: rad_msgs/Segment\n{SEGMENT}']
    else:
        parts = [ARM_ROS2, f'MSG: std_msgs/Header\n{HEADER_ROS2}', f'MSG: builtin_interfaces/Time\n{TIME_ROS2}',
                 f'MSG: rad_msgs/Joint\n{JOINT}', f'MSG: rad_msgs/Segment\n{SEGMENT}']
    return SEP.join(parts)


def typestore(ros: int):
    store = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    types = {}
    types.update(get_types_from_msg(JOINT, 'rad_msgs/msg/Joint'))
    types.update(get_types_from_msg(SEGMENT, 'rad_msgs/msg/Segment'))
    types.update(get_types_from_msg(ARM_ROS1 if ros == 1 else ARM_ROS2, 'rad_msgs/msg/BellowsArmState'))
    store.register(types)
    return store


# Receive times (ns) and values, per topic and message index k. Mirrored in crates/recordings/tests/bag.rs.
def t_array(k: int) -> int:
    return T0 + k * 10_000_000


def t_joints(k: int) -> int:
    return T0 + 3_000_000 + k * 10_000_000


def stamp_joints(k: int) -> int:
    """Header stamp: 2 ms and 123 ns before receipt, except message 5, which repeats message 4's stamp."""
    k = 4 if k == 5 else k
    return t_joints(k) - 2_000_123


def t_arm(k: int) -> int:
    return T0 + 5_000_000 + k * 20_000_000


def stamp_arm(k: int) -> int:
    return t_arm(k) - 1_000_000


def sec_nsec(ns: int) -> tuple[int, int]:
    return ns // 10**9, ns % 10**9


def array_msg(store, k: int):
    t = store.types
    dim = t['std_msgs/msg/MultiArrayDimension'](label='x', size=4, stride=4)
    layout = t['std_msgs/msg/MultiArrayLayout'](dim=[dim], data_offset=0)
    return t['std_msgs/msg/Float64MultiArray'](layout=layout, data=np.array([k * 0.5 + j for j in range(4)]))


def header(store, ros: int, k: int, ns: int, frame: str):
    t = store.types
    sec, nsec = sec_nsec(ns)
    stamp = t['builtin_interfaces/msg/Time'](sec=sec, nanosec=nsec)
    if ros == 1:
        return t['std_msgs/msg/Header'](seq=k, stamp=stamp, frame_id=frame)
    return t['std_msgs/msg/Header'](stamp=stamp, frame_id=frame)


def joints_msg(store, ros: int, k: int):
    t = store.types
    return t['sensor_msgs/msg/JointState'](
        header=header(store, ros, k, stamp_joints(k), 'base'),
        name=['j0', 'j1', 'j2'],
        position=np.array([k * 0.25 + j for j in range(3)]),
        velocity=np.array([-k * 0.125, 0.0, k * 0.125]),
        effort=np.array([], dtype=np.float64),
    )


def arm_msg(store, ros: int, k: int):
    t = store.types
    joints = [
        t['rad_msgs/msg/Joint'](label=f'j{i}' * (i + 1), flags=i, angle=k + i / 8,
                                limits=np.array([-i, 2 * i], dtype=np.int32))
        for i in range(k % 3 + 1)
    ]
    segments = [
        t['rad_msgs/msg/Segment'](id=s, length=k / 4 + s, pressure_1=s + 0.5, pressure_2=k * 0.25)
        for s in range(2)
    ]
    return t['rad_msgs/msg/BellowsArmState'](
        header=header(store, ros, k, stamp_arm(k), 'arm_base'),
        mode=k % 3,
        name='arm' + 'x' * (k % 5),
        joints=joints,
        pressure=np.array([k * 0.5, k * 0.5 + 1, k * 0.5 + 2], dtype=np.float32),
        count=k - 30,
        gain=1.5 * k,
        segments=segments,
        ticks=k * 10**12 - 7,
        ok=k % 2 == 0,
        raw=np.array([k % 7 + r for r in range(k % 4)], dtype=np.uint16),
    )


def messages(store, ros: int):
    """All messages of the good bags, in receive-time order: (topic, type, receive ns, message)."""
    out = []
    out += [('/array', 'std_msgs/msg/Float64MultiArray', t_array(k), array_msg(store, k)) for k in range(N_ARRAY)]
    out += [('/joint_states', 'sensor_msgs/msg/JointState', t_joints(k), joints_msg(store, ros, k))
            for k in range(N_JOINTS)]
    out += [('/arm', 'rad_msgs/msg/BellowsArmState', t_arm(k), arm_msg(store, ros, k)) for k in range(N_ARM)]
    out.sort(key=lambda m: m[2])
    return out


def write_ros1(path: Path) -> None:
    store = typestore(1)
    writer = Writer1(path)
    writer.set_compression(Writer1.CompressionFormat.LZ4)
    writer.chunk_threshold = 16 * 1024  # several chunks, so chunk boundaries are crossed
    with writer:
        conns = {}
        for topic, typ, _, _ in messages(store, 1):
            if topic in conns:
                continue
            if typ == 'rad_msgs/msg/BellowsArmState':
                _, md5 = store.generate_msgdef(typ)
                conns[topic] = writer.add_connection(topic, typ, msgdef=arm_definition(1), md5sum=md5)
            elif topic == '/array':
                # Two publishers on one topic: two connections, the messages alternating between them.
                conns[topic] = [writer.add_connection(topic, typ, typestore=store, callerid=f'/pub{i}')
                                for i in range(2)]
            else:
                conns[topic] = writer.add_connection(topic, typ, typestore=store)
        arrays = 0
        for topic, typ, ns, msg in messages(store, 1):
            conn = conns[topic]
            if topic == '/array':
                conn, arrays = conn[arrays % 2], arrays + 1
            writer.write(conn, ns, store.serialize_ros1(msg, typ))


def write_ros2(path: Path) -> None:
    """rosbags writes a rosbag2 directory; the fixture is the .mcap file inside it."""
    store = typestore(2)
    with tempfile.TemporaryDirectory() as tmp:
        bagdir = Path(tmp) / 'bag'
        writer = Writer2(bagdir, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        with writer:
            conns = {}
            for topic, typ, _, _ in messages(store, 2):
                if topic in conns:
                    continue
                if typ == 'rad_msgs/msg/BellowsArmState':
                    conns[topic] = writer.add_connection(topic, typ, msgdef=arm_definition(2),
                                                         rihs01=store.hash_rihs01(typ))
                else:
                    conns[topic] = writer.add_connection(topic, typ, typestore=store)
            for topic, typ, ns, msg in messages(store, 2):
                writer.write(conns[topic], ns, store.serialize_cdr(msg, typ))
        shutil.copyfile(bagdir / 'bag.mcap', path)


# --- MCAP records by hand (https://mcap.dev/spec), for what rosbags cannot write -----------------------------------
MAGIC = b'\x89MCAP0\r\n'


def mstr(s: str) -> bytes:
    b = s.encode()
    return struct.pack('<I', len(b)) + b


def record(op: int, body: bytes) -> bytes:
    return struct.pack('<BQ', op, len(body)) + body


class HandMcap:
    """An unchunked MCAP without summary: header, schemas, channels and messages in order, data end, footer."""

    def __init__(self) -> None:
        self.buf = bytearray(MAGIC + record(0x01, mstr('ros2') + mstr('make-reader-bags.py')))
        self.seq = 0

    def schema(self, sid: int, name: str, encoding: str, data: str) -> None:
        d = data.encode()
        self.buf += record(0x03, struct.pack('<H', sid) + mstr(name) + mstr(encoding) + struct.pack('<I', len(d)) + d)

    def channel(self, cid: int, sid: int, topic: str, encoding: str) -> None:
        self.buf += record(0x04, struct.pack('<HH', cid, sid) + mstr(topic) + mstr(encoding) + struct.pack('<I', 0))

    def message(self, cid: int, ns: int, data: bytes) -> None:
        self.seq += 1
        self.buf += record(0x05, struct.pack('<HIQQ', cid, self.seq, ns, ns) + bytes(data))

    def write(self, path: Path) -> None:
        self.buf += record(0x0F, struct.pack('<I', 0))
        self.buf += record(0x02, struct.pack('<QQI', 0, 0, 0))
        self.buf += MAGIC
        path.write_bytes(bytes(self.buf))


def write_ros1_in_mcap(path: Path) -> None:
    store1, store2 = typestore(1), typestore(2)
    mcap = HandMcap()
    joints_def, _ = store1.generate_msgdef('sensor_msgs/msg/JointState')
    mcap.schema(1, 'rad_msgs/BellowsArmState', 'ros1msg', arm_definition(1))
    mcap.schema(2, 'sensor_msgs/JointState', 'ros1msg', joints_def)
    mcap.schema(3, 'rad_msgs/msg/BellowsArmState', 'ros2msg', arm_definition(2))
    mcap.channel(1, 1, '/arm', 'ros1')
    mcap.channel(2, 2, '/joint_states', 'ros1')
    mcap.channel(3, 3, '/arm_be', 'cdr')
    for topic, typ, ns, msg in messages(store1, 1):
        if topic == '/arm':
            mcap.message(1, ns, store1.serialize_ros1(msg, typ))
        elif topic == '/joint_states':
            mcap.message(2, ns, store1.serialize_ros1(msg, typ))
    for topic, typ, ns, msg in messages(store2, 2):
        if topic == '/arm':
            mcap.message(3, ns, store2.serialize_cdr(msg, typ, little_endian=False))
    mcap.write(path)


def write_problems(path: Path) -> None:
    store = typestore(2)
    mcap = HandMcap()
    f64 = store.types['std_msgs/msg/Float64']
    payload = store.serialize_cdr(f64(data=1.0), 'std_msgs/msg/Float64')
    mcap.schema(1, 'std_msgs/msg/Float64', 'ros2msg', '')
    mcap.schema(2, 'rad_msgs/msg/Broken', 'ros2msg', 'float64 x\nrad_msgs/Missing m\n')
    mcap.schema(3, 'test_msgs/msg/Pair', 'ros2msg', 'float64 a\nfloat64 b\n')
    mcap.channel(1, 0, '/raw', 'cdr')
    mcap.channel(2, 1, '/empty', 'cdr')
    mcap.channel(3, 2, '/broken', 'cdr')
    mcap.channel(4, 0, '/json', 'json')
    mcap.channel(5, 3, '/short', 'cdr')
    for k in range(3):
        ns = T0 + k * 10**9
        mcap.message(1, ns, payload)
        mcap.message(2, ns, payload)
        mcap.message(3, ns, payload)
        mcap.message(4, ns, b'{"data": 1.0}')
        # a Pair whose b is missing: encapsulation header and a alone
        mcap.message(5, ns, b'\x00\x01\x00\x00' + struct.pack('<d', 0.5 + k))
    mcap.write(path)


def write_backwards(path: Path) -> None:
    store = get_typestore(Stores.ROS1_NOETIC)
    f64 = store.types['std_msgs/msg/Float64']
    with Writer1(path) as writer:
        conn = writer.add_connection('/x', 'std_msgs/msg/Float64', typestore=store)
        for i, secs in enumerate([1.0, 2.0, 2.0, 3.0, 2.5]):
            writer.write(conn, T0 + int(secs * 10**9), store.serialize_ros1(f64(data=float(i)), 'std_msgs/msg/Float64'))


def write_nan(path: Path) -> None:
    store = get_typestore(Stores.ROS2_HUMBLE)
    f64 = store.types['std_msgs/msg/Float64']
    with tempfile.TemporaryDirectory() as tmp:
        bagdir = Path(tmp) / 'bag'
        with Writer2(bagdir, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            conn = writer.add_connection('/x', 'std_msgs/msg/Float64', typestore=store)
            for k in range(6):
                value = math.nan if k == 3 else float(k)
                writer.write(conn, T0 + k * 10**8, store.serialize_cdr(f64(data=value), 'std_msgs/msg/Float64'))
        shutil.copyfile(bagdir / 'bag.mcap', path)


def truncate(src: Path, dst: Path) -> None:
    data = src.read_bytes()
    dst.write_bytes(data[: len(data) * 6 // 10])


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    names = ['ros1.bag', 'ros2.mcap', 'ros1-in-mcap.mcap', 'backwards.bag', 'nan.mcap', 'problems.mcap',
             'truncated.bag', 'truncated.mcap']
    for name in names:
        (OUT / name).unlink(missing_ok=True)
    write_ros1(OUT / 'ros1.bag')
    write_ros2(OUT / 'ros2.mcap')
    write_ros1_in_mcap(OUT / 'ros1-in-mcap.mcap')
    write_backwards(OUT / 'backwards.bag')
    write_nan(OUT / 'nan.mcap')
    write_problems(OUT / 'problems.mcap')
    truncate(OUT / 'ros1.bag', OUT / 'truncated.bag')
    truncate(OUT / 'ros2.mcap', OUT / 'truncated.mcap')
    for name in names:
        print(f'{OUT / name}: {(OUT / name).stat().st_size} bytes')


if __name__ == '__main__':
    main()
