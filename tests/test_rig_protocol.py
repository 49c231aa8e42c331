"""The rig's datagram protocol (codegen/rig_protocol.py) on the host's side: what it packs it
unpacks to the same, and every malformed datagram is refused, not half read. The firmware's
side of the same layout is tests/test_boundaries.py's (the generated tvude_rig.py)."""

from __future__ import annotations

import pytest
from tvude.codegen.errors import ModelError
from tvude.codegen.rig_protocol import (
    FLAG_CONTROL,
    FLAG_EXTENDED,
    HEADER,
    MAGIC,
    MAX_DATA,
    SYNC,
    VERSION,
    Datagram,
    control,
    pack_datagram,
    parse_address,
    unpack_datagram,
)


def test_a_packed_datagram_unpacks_to_the_same():
    raw = pack_datagram(2, 0x1ABCDEF, b"\x01\x02\x03", cycle=2**32 + 5, flags=FLAG_EXTENDED)
    assert len(raw) == HEADER.size + 3
    assert unpack_datagram(raw) == Datagram(FLAG_EXTENDED, 2, 0x1ABCDEF, 5, b"\x01\x02\x03")
    sync = unpack_datagram(control(SYNC, 7, b"t"))
    assert sync.control and sync.can_id == SYNC and sync.cycle == 7 and sync.data == b"t"
    assert sync.flags == FLAG_CONTROL and not unpack_datagram(raw).control


def test_unpack_refuses_every_malformed_datagram():
    good = pack_datagram(1, 0x181, b"\x01\x02", cycle=7)
    assert unpack_datagram(good) is not None
    too_long = HEADER.pack(MAGIC, VERSION, 0, 0, MAX_DATA + 1, 0x181, 0) + bytes(MAX_DATA + 1)
    bad = {
        "empty": b"",
        "shorter than the header": good[:HEADER.size - 1],
        "another magic": b"XX" + good[2:],
        "another version": good[:2] + bytes([(VERSION + 1) % 256]) + good[3:],
        "more bytes than its length": good + b"\x00",
        "fewer bytes than its length": good[:-1],
        "more data than a CAN FD frame": too_long,
    }
    assert {why: unpack_datagram(raw) for why, raw in bad.items()} == dict.fromkeys(bad)


@pytest.mark.parametrize("channel, address", [("127.0.0.1:43120", ("127.0.0.1", 43120)),
                                              (":5000", ("127.0.0.1", 5000)),
                                              ("5000", ("127.0.0.1", 5000)),
                                              ("localhost:1", ("localhost", 1))])
def test_a_rig_address_is_host_and_port(channel, address):
    assert parse_address(channel) == address


@pytest.mark.parametrize("channel", ["127.0.0.1:", "127.0.0.1:port", ""])
def test_a_bad_rig_address_is_one_line(channel):
    with pytest.raises(ModelError, match=f"rig address '{channel}': expected HOST:PORT"):
        parse_address(channel)
