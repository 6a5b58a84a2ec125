#!/usr/bin/env python3
"""Writes realistic recordings of the simulated Grub (moldy's soft pneumatic joint) into tests/data/grub-bags/.

What it makes:

  session_a.bag          ROS 1 bag, 60 s, lz4 chunks; the angle topic has one 0.6 s gap in the middle (no
                         /grub/joint_0/angle_state message measured in [29.7, 30.3) s of simulated time)
  session_b.mcap         ROS 2 bag, one MCAP file (zstd chunks, CDR), 60 s, no gap
  session_c.bag          ROS 1 bag, 20 s, uncompressed (as `rosbag record` writes by default), no gap
  truth_session_b.csv    the noise-free trajectory behind session_b at 50 Hz: time (s after the receive time of the
                         session's first message), the 8 states, the 4 commands, and stamp_ns (that instant as a
                         Unix time in ns, the clock of the bag's header stamps and receive times)

Why: the import tests need recordings as a robot leaves them (several topics at their own rates, jittered receive
times, transport delay, sensor noise, custom message types, a dropout), written by an independent writer (the
`rosbags` package, not moldy), and a ground truth to compare what moldy resamples from them against.

How each session is made:

  1. Commands by the MoLDy data-collection protocol: 2 s steady at 200 kPa on all four chambers, then each input
     independently steps to a uniformly random pressure and holds it for a uniformly random 1–5 s, then 2 s steady at
     200 kPa again. Commands change only on the 50 Hz grid of the command topic, so that topic sees every command.
     The random pressures are drawn from [140, 260] kPa, not from the grub's full input bounds [0, 275]: opposing
     chambers 275 kPa apart bend the joint to about 3 rad, far outside its angle bounds (±π/2). With at most 120 kPa
     between opposing chambers the worst case stays at |u|, |v| < 1.36 rad and |u̇|, |v̇| < 3.7 rad/s (bounds ±2π), so
     every recorded value lies inside the bounds without clamping (the script checks this).
  2. `moldy simulate tests/data/grub_sim.yaml --commands CMDS.csv --out TRAJ.csv --dt 0.002` from the grub's default
     state (straight, at rest, 200 kPa: an equilibrium of the steady command).
  3. Sampling like a robot: header stamps at the true measurement times (a regular grid per topic, random phase),
     receive time = stamp + a fixed transport delay + uniform jitter of ±20 % of the topic's period (never
     reordering a topic), values linearly interpolated from the 0.002 s trajectory, plus Gaussian sensor noise.

  topic                              type                           rate    delay  noise σ
  /grub/joint_0/angle_state          grub_msgs/JointAngles          120 Hz  3 ms   0.002 rad
  /grub/joint_0/pressure_state       grub_msgs/BellowsPressure       90 Hz  4 ms   0.5 kPa (stored as float32)
  /grub/joint_0/pressure_command     std_msgs/Float64MultiArray      50 Hz  5 ms   none (no header: its time is
                                                                                   the receive time; the command
                                                                                   takes effect at receive − delay
                                                                                   − jitter)

Seeds (numpy default_rng): commands 11, 12, 13 and sampling/noise 111, 112, 113 for sessions a, b, c.

Install and run, from the repository root (it needs a moldy binary with `moldy simulate`; $MOLDY picks one, else
/tmp/moldy-sim, else target/debug/moldy):

  pip install rosbags          # 0.11.9 was used; the repository's .venv has it
  python3 tests/data/make-grub-bags.py [--keep DIR]   # --keep: also leave the commands and trajectory CSVs in DIR

Re-running rewrites the same bytes (fixed seeds, fixed start times). The lengths keep grub-bags/ under 2.5 MB.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
OUT = HERE / 'grub-bags'
SPEC = HERE / 'grub_sim.yaml'

DT = 0.002  # simulation period, s
STEADY = 2.0  # steady segment at the start and the end, s
P_STEADY = 200.0  # kPa: the middle of the command range and the grub's default state
P_LO, P_HI = 140.0, 260.0  # range of the random commands, kPa (inside the input bounds [0, 275])
HOLD_LO, HOLD_HI = 1.0, 5.0  # hold time of each random command, s
CMD_PERIOD = 0.02  # the command topic's period; commands change only on this grid
# Bounds of the grub (src/plant/grub.rs): p0..p3, u_dot, v_dot, u, v.
X_MIN = np.array([0, 0, 0, 0, -2 * np.pi, -2 * np.pi, -np.pi / 2, -np.pi / 2])
X_MAX = np.array([275, 275, 275, 275, 2 * np.pi, 2 * np.pi, np.pi / 2, np.pi / 2])
STATES = ['p0', 'p1', 'p2', 'p3', 'u_dot', 'v_dot', 'u', 'v']
INPUTS = ['p0_cmd', 'p1_cmd', 'p2_cmd', 'p3_cmd']

ANGLE_TOPIC = '/grub/joint_0/angle_state'
PRESSURE_TOPIC = '/grub/joint_0/pressure_state'
COMMAND_TOPIC = '/grub/joint_0/pressure_command'
ANGLE_TYPE = 'grub_msgs/msg/JointAngles'
PRESSURE_TYPE = 'grub_msgs/msg/BellowsPressure'
COMMAND_TYPE = 'std_msgs/msg/Float64MultiArray'


@dataclass(frozen=True)
class Topic:
    rate: float  # Hz
    delay: float  # transport delay, s
    sigma: float  # sensor noise


ANGLE = Topic(rate=120.0, delay=0.003, sigma=0.002)
PRESSURE = Topic(rate=90.0, delay=0.004, sigma=0.5)
COMMAND = Topic(rate=50.0, delay=0.005, sigma=0.0)
JITTER = 0.2  # receive-time jitter, ± this share of the period


@dataclass(frozen=True)
class Session:
    name: str  # file name
    ros: int  # 1: ROS 1 bag, 2: ROS 2 MCAP
    duration: float  # s of simulated time
    cmd_seed: int
    sample_seed: int
    t0_ns: int  # Unix time of simulated time 0, ns
    compression: str  # '' (none), 'lz4' (ROS 1), 'zstd' (MCAP)
    gap: tuple[float, float] | None = None  # no angle measured in [start, end) of simulated time


SESSIONS = [
    Session('session_a.bag', 1, 60.0, 11, 111, 1_714_000_000_000_000_000, 'lz4', gap=(29.7, 30.3)),
    Session('session_b.mcap', 2, 60.0, 12, 112, 1_714_000_600_000_000_000, 'zstd'),
    Session('session_c.bag', 1, 20.0, 13, 113, 1_714_001_200_000_000_000, ''),
]

# The custom types, as the lab's grub_msgs package would define them; the same text serves ROS 1 and ROS 2
# (`std_msgs/Header` is a valid spelling in both).
JOINT_ANGLES_MSG = """\
std_msgs/Header header
float64 u
float64 v
"""
BELLOWS_PRESSURE_MSG = """\
std_msgs/Header header
float32[4] pressure
string unit
"""


def typestore(ros: int):
    store = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    types = {}
    types.update(get_types_from_msg(JOINT_ANGLES_MSG, ANGLE_TYPE))
    types.update(get_types_from_msg(BELLOWS_PRESSURE_MSG, PRESSURE_TYPE))
    store.register(types)
    return store


# --- commands and simulation ---------------------------------------------------------------------------------------
def commands(s: Session) -> np.ndarray:
    """One row per DT of simulated time, (duration / DT) × 4, kPa."""
    rng = np.random.default_rng(s.cmd_seed)
    n = round(s.duration / DT)
    per_cmd = round(CMD_PERIOD / DT)
    lo_k, hi_k = round(STEADY / CMD_PERIOD), round((s.duration - STEADY) / CMD_PERIOD)  # in command periods
    out = np.full((n, 4), P_STEADY)
    for j in range(4):
        k = lo_k
        while k < hi_k:
            hold = max(1, round(rng.uniform(HOLD_LO, HOLD_HI) / CMD_PERIOD))
            value = rng.uniform(P_LO, P_HI)
            end = min(k + hold, hi_k)
            out[k * per_cmd:end * per_cmd, j] = value
            k = end
    return out


def moldy() -> list[str]:
    for cand in [os.environ.get('MOLDY'), '/tmp/moldy-sim', str(REPO / 'target/debug/moldy')]:
        if cand and Path(cand).is_file():
            return [cand]
    sys.exit('no moldy binary: set $MOLDY')


def simulate(cmds: np.ndarray, work: Path, name: str) -> np.ndarray:
    """The trajectory: rows at k·DT, k = 0..n, columns time, 8 states, 4 commands."""
    cmd_csv, traj_csv = work / f'{name}_commands.csv', work / f'{name}_trajectory.csv'
    np.savetxt(cmd_csv, cmds, delimiter=',', header=','.join(INPUTS), comments='', fmt='%.17g')
    env = dict(os.environ)
    torch_lib = REPO / '.venv/torch/lib'
    if torch_lib.is_dir():
        env['LD_LIBRARY_PATH'] = f"{torch_lib}:{env.get('LD_LIBRARY_PATH', '')}"
    subprocess.run([*moldy(), 'simulate', str(SPEC), '--commands', str(cmd_csv), '--out', str(traj_csv),
                    '--dt', str(DT)], check=True, env=env, stdout=subprocess.DEVNULL)
    with traj_csv.open() as f:
        header = f.readline().strip().split(',')
    assert header == ['time', *STATES, *INPUTS], header
    traj = np.loadtxt(traj_csv, delimiter=',', skiprows=1)
    assert traj.shape == (len(cmds) + 1, 13), traj.shape
    assert np.allclose(traj[:, 0], np.arange(len(cmds) + 1) * DT)
    assert np.array_equal(traj[:-1, 9:], cmds)
    assert np.all(traj[:, 1:9] > X_MIN) and np.all(traj[:, 1:9] < X_MAX), 'the trajectory leaves the bounds'
    return traj


def states_at(traj: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The 8 states at simulated times t, linearly interpolated."""
    return np.stack([np.interp(t, traj[:, 0], traj[:, 1 + i]) for i in range(8)], axis=1)


def commands_at(cmds: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The commands in effect at simulated times t (held over each period)."""
    k = np.clip(np.floor(t / DT + 1e-9).astype(int), 0, len(cmds) - 1)
    return cmds[k]


# --- sampling --------------------------------------------------------------------------------------------------------
@dataclass
class Samples:
    t: np.ndarray  # measurement times, s of simulated time
    stamp_ns: np.ndarray  # header stamps
    recv_ns: np.ndarray  # receive times
    values: np.ndarray  # rows of values


def sample(topic: Topic, rng, t_end: float, phase: float, gap=None) -> tuple[np.ndarray, np.ndarray]:
    """Measurement times on the topic's grid from `phase` to before t_end, and their receive times (s)."""
    period = 1.0 / topic.rate
    t = phase + period * np.arange(int((t_end - phase) / period) + 1)
    t = t[t < t_end]
    recv = t + topic.delay + rng.uniform(-JITTER * period, JITTER * period, len(t))
    if gap is not None:
        keep = (t < gap[0]) | (t >= gap[1])
        t, recv = t[keep], recv[keep]
    return t, recv


def to_ns(s: Session, t: np.ndarray) -> np.ndarray:
    return s.t0_ns + np.round(t * 1e9).astype(np.int64)


def make_samples(s: Session, traj: np.ndarray, cmds: np.ndarray) -> dict[str, Samples]:
    rng = np.random.default_rng(s.sample_seed)
    t_end = traj[-1, 0]
    out = {}
    # angles and pressures: random phase within a period; commands on the grid the commands change on
    t, recv = sample(ANGLE, rng, t_end, rng.uniform(0, 1 / ANGLE.rate), s.gap)
    x = states_at(traj, t)
    uv = x[:, 6:8] + rng.normal(0.0, ANGLE.sigma, (len(t), 2))
    out[ANGLE_TOPIC] = Samples(t, to_ns(s, t), to_ns(s, recv), uv)
    t, recv = sample(PRESSURE, rng, t_end, rng.uniform(0, 1 / PRESSURE.rate))
    x = states_at(traj, t)
    p = (x[:, 0:4] + rng.normal(0.0, PRESSURE.sigma, (len(t), 4))).astype(np.float32)
    out[PRESSURE_TOPIC] = Samples(t, to_ns(s, t), to_ns(s, recv), p)
    t, recv = sample(COMMAND, rng, t_end, 0.0)
    out[COMMAND_TOPIC] = Samples(t, to_ns(s, t), to_ns(s, recv), commands_at(cmds, t))
    for name, smp in out.items():
        assert np.all(np.diff(smp.recv_ns) > 0), f'{name}: receive times reorder'
        assert np.all(smp.recv_ns > smp.stamp_ns), f'{name}: received before measured'
    lo = np.concatenate([X_MIN, np.zeros(4)])
    hi = np.concatenate([X_MAX, np.full(4, 275.0)])
    for name, smp, cols in [(ANGLE_TOPIC, out[ANGLE_TOPIC], [6, 7]), (PRESSURE_TOPIC, out[PRESSURE_TOPIC], [0, 1, 2, 3]),
                            (COMMAND_TOPIC, out[COMMAND_TOPIC], [8, 9, 10, 11])]:
        v = smp.values.astype(np.float64)
        assert np.all(v > lo[cols]) and np.all(v < hi[cols]), f'{name}: a value leaves the bounds'
    return out


# --- messages ----------------------------------------------------------------------------------------------------------
def header(store, ros: int, seq: int, ns: int, frame: str):
    t = store.types
    stamp = t['builtin_interfaces/msg/Time'](sec=int(ns // 10**9), nanosec=int(ns % 10**9))
    if ros == 1:
        return t['std_msgs/msg/Header'](seq=seq, stamp=stamp, frame_id=frame)
    return t['std_msgs/msg/Header'](stamp=stamp, frame_id=frame)


def messages(store, ros: int, smp: dict[str, Samples]):
    """(receive ns, topic, type, message) in receive-time order."""
    t = store.types
    out = []
    a = smp[ANGLE_TOPIC]
    for k in range(len(a.t)):
        msg = t[ANGLE_TYPE](header=header(store, ros, k, int(a.stamp_ns[k]), 'grub_joint_0'),
                            u=float(a.values[k, 0]), v=float(a.values[k, 1]))
        out.append((int(a.recv_ns[k]), ANGLE_TOPIC, ANGLE_TYPE, msg))
    p = smp[PRESSURE_TOPIC]
    for k in range(len(p.t)):
        msg = t[PRESSURE_TYPE](header=header(store, ros, k, int(p.stamp_ns[k]), 'grub_joint_0'),
                               pressure=p.values[k].copy(), unit='kPa')
        out.append((int(p.recv_ns[k]), PRESSURE_TOPIC, PRESSURE_TYPE, msg))
    c = smp[COMMAND_TOPIC]
    layout = t['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0)
    for k in range(len(c.t)):
        msg = t[COMMAND_TYPE](layout=layout, data=np.array(c.values[k], dtype=np.float64))
        out.append((int(c.recv_ns[k]), COMMAND_TOPIC, COMMAND_TYPE, msg))
    out.sort(key=lambda m: m[0])
    return out


def write_ros1(path: Path, s: Session, smp: dict[str, Samples]) -> None:
    store = typestore(1)
    path.unlink(missing_ok=True)
    writer = Writer1(path)
    if s.compression == 'lz4':
        writer.set_compression(Writer1.CompressionFormat.LZ4)
    with writer:
        conns = {}
        for ns, topic, typ, msg in messages(store, 1, smp):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, typ, typestore=store, callerid='/grub_driver')
            writer.write(conns[topic], ns, store.serialize_ros1(msg, typ))


def write_ros2(path: Path, s: Session, smp: dict[str, Samples]) -> None:
    """rosbags writes a rosbag2 directory (metadata.yaml and the .mcap); the fixture is the .mcap alone."""
    store = typestore(2)
    with tempfile.TemporaryDirectory() as tmp:
        bagdir = Path(tmp) / path.stem
        writer = Writer2(bagdir, version=9, storage_plugin=StoragePlugin.MCAP)
        if s.compression == 'zstd':
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        with writer:
            conns = {}
            for ns, topic, typ, msg in messages(store, 2, smp):
                if topic not in conns:
                    conns[topic] = writer.add_connection(topic, typ, typestore=store)
                writer.write(conns[topic], ns, store.serialize_cdr(msg, typ))
        mcaps = list(bagdir.glob('*.mcap'))
        assert len(mcaps) == 1, mcaps
        path.unlink(missing_ok=True)
        shutil.copyfile(mcaps[0], path)


def write_truth(path: Path, s: Session, traj: np.ndarray, cmds: np.ndarray, smp: dict[str, Samples]) -> None:
    """The noise-free states and commands at 50 Hz from the receive time of the session's first message."""
    first_ns = min(int(v.recv_ns[0]) for v in smp.values())
    first = (first_ns - s.t0_ns) / 1e9  # in simulated time
    rel = np.arange(int((traj[-1, 0] - first) / 0.02) + 1) * 0.02
    rel = rel[first + rel <= traj[-1, 0]]
    t = first + rel
    x = states_at(traj, t)
    u = commands_at(cmds, t)
    stamp = first_ns + np.round(rel * 1e9).astype(np.int64)
    with path.open('w') as f:
        f.write(','.join(['time', *STATES, *INPUTS, 'stamp_ns']) + '\n')
        for k in range(len(t)):
            row = [f'{rel[k]:.6g}'] + [f'{v:.6g}' for v in x[k]] + [f'{v:.6g}' for v in u[k]] + [str(stamp[k])]
            f.write(','.join(row) + '\n')


# --- checks ------------------------------------------------------------------------------------------------------------
def read_back(path: Path, s: Session, smp: dict[str, Samples]) -> dict[str, tuple[str, int]]:
    """Reopens a written bag with rosbags' readers and compares every message with what was written."""
    from rosbags.highlevel import AnyReader

    counts: dict[str, int] = {}
    # AnyReader takes the message definitions from the file itself (a lone .mcap is read without metadata.yaml)
    with AnyReader([path], default_typestore=typestore(s.ros)) as r:
        rows = [(c.topic, c.msgtype, ns, r.deserialize(raw, c.msgtype)) for c, ns, raw in r.messages()]
        types = {c.topic: c.msgtype for c in r.connections}
    idx: dict[str, int] = {}
    for topic, typ, ns, msg in rows:
        k = idx.get(topic, 0)
        idx[topic] = k + 1
        want = smp[topic]
        assert ns == want.recv_ns[k], (topic, k, ns, want.recv_ns[k])
        if topic == ANGLE_TOPIC:
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == want.stamp_ns[k]
            assert (msg.u, msg.v) == tuple(want.values[k]), (topic, k)
        elif topic == PRESSURE_TOPIC:
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == want.stamp_ns[k]
            assert np.array_equal(msg.pressure, want.values[k]) and msg.unit == 'kPa', (topic, k)
        else:
            assert np.array_equal(msg.data, want.values[k]) and len(msg.layout.dim) == 0, (topic, k)
    for topic, v in smp.items():
        assert idx.get(topic) == len(v.t), (topic, idx.get(topic), len(v.t))
        counts[topic] = idx[topic]
    return {t: (types[t], counts[t]) for t in counts}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--keep', type=Path, help='also keep the commands and trajectory CSVs here')
    args = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for s in SESSIONS:
            cmds = commands(s)
            traj = simulate(cmds, work, Path(s.name).stem)
            smp = make_samples(s, traj, cmds)
            path = OUT / s.name
            (write_ros1 if s.ros == 1 else write_ros2)(path, s, smp)
            if s.name == 'session_b.mcap':
                write_truth(OUT / 'truth_session_b.csv', s, traj, cmds, smp)
            got = read_back(path, s, smp)
            first = min(int(v.recv_ns[0]) for v in smp.values())
            last = max(int(v.recv_ns[-1]) for v in smp.values())
            print(f'{path.relative_to(REPO)}: {path.stat().st_size} bytes, {(last - first) / 1e9:.3f} s of messages '
                  f'(ROS {s.ros}, compression {s.compression or "none"}, seeds {s.cmd_seed}/{s.sample_seed})')
            for topic, (typ, n) in got.items():
                print(f'  {topic:34s} {typ:32s} {n:6d} messages')
            if s.gap:
                a = smp[ANGLE_TOPIC]
                k = int(np.argmax(np.diff(a.t)))
                print(f'  gap: no angle measured in [{s.gap[0]}, {s.gap[1]}) s of simulated time; stamps jump from '
                      f'{a.stamp_ns[k]} to {a.stamp_ns[k + 1]} ({(a.t[k + 1] - a.t[k]):.4f} s), i.e. '
                      f'{(a.recv_ns[k] - first) / 1e9:.4f} to {(a.recv_ns[k + 1] - first) / 1e9:.4f} s of receive '
                      'time after the first message')
    truth = OUT / 'truth_session_b.csv'
    print(f'{truth.relative_to(REPO)}: {truth.stat().st_size} bytes')
    total = sum(f.stat().st_size for f in OUT.iterdir())
    print(f'{OUT.relative_to(REPO)}/: {total} bytes in all')


if __name__ == '__main__':
    main()
