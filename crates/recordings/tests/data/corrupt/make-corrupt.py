#!/usr/bin/env python3
"""Corrupt bags that crashed or could crash the readers before they were bounded (issue #29), made from the
reader fixtures in tests/data/readers by the edits below. Run from this directory: `python3 make-corrupt.py`.

  overwritten.mcap   ros2.mcap with 3000 bytes from byte 11225 (the first record after its one chunk, a message
                     index) overwritten by a xorshift64 stream seeded 29: the record's length field then reads as
                     5980780305270618535, which the `mcap` crate's linear reader tries to allocate (the issue's
                     report: "memory allocation of 5825660477813329212 bytes failed", from another overwrite).
  huge-chunk.bag     ros1.bag with its first chunk's `size` (the uncompressed size) set to 0xFFFFFFFF, which the
                     `rosbag` crate reserved before decompressing (4 GiB for a 16 KiB chunk).

Not made here: stamps-one-rounding-apart.bag is the ROS 1 fuzz test's shrunk input (tests/fuzz.rs,
`ros1_bag_reader`, a mutation of the synthetic uncompressed bag), kept as the fuzzer printed it: two of its stamps
are distinct nanoseconds that round to one f64 second.
"""
import struct
from pathlib import Path

READERS = Path(__file__).resolve().parents[5] / 'tests' / 'data' / 'readers'


def xorshift(seed, n):
    out = bytearray()
    x = seed
    while len(out) < n:
        x ^= (x << 13) & 0xFFFFFFFFFFFFFFFF
        x ^= x >> 7
        x ^= (x << 17) & 0xFFFFFFFFFFFFFFFF
        out += struct.pack('<Q', x)
    return bytes(out[:n])


mcap = bytearray((READERS / 'ros2.mcap').read_bytes())
at = 11225
assert mcap[at] == 0x07, 'the record after the chunk is a message index'
mcap[at:at + 3000] = xorshift(29, 3000)
Path('overwritten.mcap').write_bytes(mcap)
print('overwritten.mcap: the record at', at, 'claims', struct.unpack('<Q', mcap[at + 1:at + 9])[0], 'bytes')

bag = bytearray((READERS / 'ros1.bag').read_bytes())
field = b'size='
k = bag.index(b'op=\x05')  # the first chunk record's header
k = bag.index(field, k - 64)
bag[k + len(field):k + len(field) + 4] = b'\xff\xff\xff\xff'
Path('huge-chunk.bag').write_bytes(bag)
print('huge-chunk.bag: the size field at byte', k + len(field))

# header-at-end.bag: ros1.bag cut right after the header of its last record (in the index), so the file ends where
# that record's data length should be; found by the fuzz test, which saw the error placed at the file's length.
bag = (READERS / 'ros1.bag').read_bytes()
at = bag.index(b'index_pos=') + len(b'index_pos=')
pos = struct.unpack('<Q', bag[at:at + 8])[0]
last = pos
while pos < len(bag):
    last = pos
    header_len = struct.unpack('<I', bag[pos:pos + 4])[0]
    data_len = struct.unpack('<I', bag[pos + 4 + header_len:pos + 8 + header_len])[0]
    pos += 8 + header_len + data_len
header_len = struct.unpack('<I', bag[last:last + 4])[0]
Path('header-at-end.bag').write_bytes(bag[:last + 4 + header_len])
print('header-at-end.bag: the last record starts at byte', last, 'and the file ends after its header')
