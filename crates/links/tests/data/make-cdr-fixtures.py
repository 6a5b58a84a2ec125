#!/usr/bin/env python3
"""Writes the CDR fixtures of `moldy_links::cdr` into crates/links/tests/data/cdr/.

The payloads come from an independent serializer, the `rosbags` package (ROS 2 Humble type store), so the Rust
encoder and decoder are checked against bytes they did not produce themselves. Each `NAME.cdr` is one serialized
message with its 4-byte encapsulation header; `pkg.msg.Type.ros2msg` is the schema text rosbags generates for a type
(what ROS 2 bag writers store in an MCAP schema); `messages.json` lists every fixture with its type and the values it
holds, and says whether moldy's encoder should reproduce its bytes exactly (`exact`): it cannot where the message
carries what `Arrays` has no place for (a layout's dimensions, a frame id) or where it is big-endian.

The cases aim at CDR's alignment rules: empty sequences (no padding before an absent double), strings whose lengths
leave every remainder modulo 4 and 8, a float64 sequence after names that end off an 8-byte boundary.

Install and run, from the repository root:

  pip install rosbags          # 0.11 was used; the repository's .venv has it
  python3 crates/links/tests/data/make-cdr-fixtures.py
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_typestore

OUT = Path(__file__).resolve().parent / 'cdr'

ts = get_typestore(Stores.ROS2_HUMBLE)
F64MA = 'std_msgs/msg/Float64MultiArray'
JS = 'sensor_msgs/msg/JointState'
Layout = ts.types['std_msgs/msg/MultiArrayLayout']
Dim = ts.types['std_msgs/msg/MultiArrayDimension']
Float64MultiArray = ts.types[F64MA]
JointState = ts.types[JS]
Header = ts.types['std_msgs/msg/Header']
Time = ts.types['builtin_interfaces/msg/Time']


def f64(values: list[float]) -> np.ndarray:
    return np.array(values, dtype=np.float64)


def array(name: str, data: list[float], dims: list[tuple[str, int, int]] = (), offset: int = 0) -> dict:
    layout = Layout(dim=[Dim(label=l, size=s, stride=st) for l, s, st in dims], data_offset=offset)
    msg = Float64MultiArray(layout=layout, data=f64(data))
    return {
        'name': name,
        'type': F64MA,
        'message': msg,
        'exact': not dims and offset == 0,
        'values': {'data': data, 'dims': [list(d) for d in dims], 'data_offset': offset},
    }


def joints(
    name: str,
    sec: int,
    nanosec: int,
    names: list[str],
    position: list[float],
    velocity: list[float],
    effort: list[float],
    frame_id: str = '',
    little_endian: bool = True,
) -> dict:
    msg = JointState(
        header=Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame_id),
        name=names,
        position=f64(position),
        velocity=f64(velocity),
        effort=f64(effort),
    )
    return {
        'name': name,
        'type': JS,
        'message': msg,
        'little_endian': little_endian,
        'exact': frame_id == '' and little_endian,
        'values': {
            'sec': sec,
            'nanosec': nanosec,
            'frame_id': frame_id,
            'names': names,
            'position': position,
            'velocity': velocity,
            'effort': effort,
        },
    }


CASES = [
    array('array-empty', []),
    array('array-values', [1.5, -2.25, 1e-300, 3.141592653589793, -0.0, 1.7976931348623157e308]),
    # Labels of lengths 1, 3 and 6 (with their NUL: 2, 4, 7 bytes) leave the data count off an 8-byte boundary.
    array('array-dims', [0.5, 1.5, 2.5, 3.5, 4.5, 5.5], [('x', 2, 6), ('abc', 3, 3), ('joints', 1, 1)], 0),
    array('array-offset', [9.0, 8.0, 7.0], [('row', 3, 3)], 1),
    joints('joints-empty', 0, 0, [], [], [], []),
    # Names of lengths 1..5: every string's end lands at another remainder modulo 4.
    joints(
        'joints-odd-names',
        12,
        345678901,
        ['a', 'bc', 'def', 'ghij', 'klmno'],
        [0.1, -0.2, 0.3, -0.4, 0.5],
        [1.0, 2.0, 3.0, 4.0, 5.0],
        [],
    ),
    joints('joints-position-only', 1700000000, 250000000, ['shoulder', 'elbow'], [1.25, -1.25], [], []),
    joints('joints-effort-only', 3, 999999999, ['wrist'], [], [], [42.0]),
    # Non-ASCII names: the length counts UTF-8 bytes.
    joints('joints-utf8', 7, 1, ['Gelenk_ä', 'ω'], [2.0, 3.0], [-2.0, -3.0], [0.0, 1e-9]),
    joints('joints-frame', 1700000001, 5, ['j0', 'j1', 'j2'], [1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0],
           frame_id='base_link'),
    joints('joints-big-endian', 1700000001, 5, ['j0', 'j1', 'j2'], [1.0, 2.0, 3.0], [4.0, 5.0, 6.0],
           [7.0, 8.0, 9.0], frame_id='base_link', little_endian=False),
]


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for old in [*OUT.glob('*.cdr'), *OUT.glob('*.ros2msg')]:
        old.unlink()
    listing = []
    for case in CASES:
        raw = ts.serialize_cdr(case['message'], case['type'], little_endian=case.get('little_endian', True))
        (OUT / f"{case['name']}.cdr").write_bytes(bytes(raw))
        listing.append({'name': case['name'], 'type': case['type'], 'exact': case['exact'], **case['values']})
    # The schema texts rosbags would put in an MCAP file, to hold `cdr::definition` against.
    for typename in (F64MA, JS):
        text, _ = ts.generate_msgdef(typename, ros_version=2)
        (OUT / (typename.replace('/', '.') + '.ros2msg')).write_text(text, encoding='utf-8')
    # One message a line, so that a changed fixture shows as a changed line.
    lines = ',\n'.join('  ' + json.dumps(m, ensure_ascii=False) for m in listing)
    (OUT / 'messages.json').write_text('{"messages": [\n' + lines + '\n]}\n', encoding='utf-8')


if __name__ == '__main__':
    main()
