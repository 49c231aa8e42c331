# MicroPython (runs inside the firmware's interpreter, beside fw_link): the firmware's host
# link read one frame at a time, the reference its loop's drain (tvmav.drain, one C call that
# queues setpoints on the way) is checked against in tests/test_firmware_mavlink.py, and the
# host link of the rig's stand-in firmware (tests/rig_fake_firmware.py). The firmware itself
# reads only through Link.drain; this was its Link.next.
import fw_link
from fw_link import (
    BAD,
    HEARTBEAT,
    LS_BAD,
    LS_COMPID,
    LS_REPLAY,
    LS_RX_AT,
    LS_RX_N,
    LS_SIGNATURE,
    LS_SYSID,
    LS_UNSIGNED,
    NONE,
    OTHER,
    RX_LEN,
    SETPOINT,
)

tvmav = fw_link.tvmav


def next_frame(link, hw):
    """The next frame of `link` (a fw_link.Link; a datagram is read through hw.link_recv when
    the last is used up): its kind. Its payload is then in link.pay (a setpoint too: nothing
    is queued); refusals are counted in link.ls as the drain counts them."""
    ls = link.ls
    at = ls[LS_RX_AT]
    if at >= ls[LS_RX_N]:
        got = hw.link_recv(link.rx)
        ls[LS_RX_N] = got or 0
        ls[LS_RX_AT] = at = 0
        if not got:
            return NONE
        if got > RX_LEN:             # longer than the buffer: not read, dropped
            ls[LS_RX_N] = 0
            ls[LS_BAD] += 1
            return BAD
    r = tvmav.take(link.st, link.rx, at, ls[LS_RX_N], link.pay, link.reads)
    ls[LS_RX_AT] = at + (r >> 8)
    kind = r & 0xFF
    if kind == SETPOINT:
        return SETPOINT
    if kind < 16:
        if kind == HEARTBEAT and not link.rx[at + 2] & 1:
            return OTHER             # an unsigned one (a ground station watching) is not
                                     # the host's: it must not keep the host watchdog fed
        if kind != OTHER:
            ls[LS_SYSID] = link.rx[at + 5]
            ls[LS_COMPID] = link.rx[at + 6]
        return kind
    verdict = kind >> 4              # refused: counted
    if verdict == tvmav.REPLAY:
        ls[LS_REPLAY] += 1
    elif verdict == tvmav.UNSIGNED:
        ls[LS_UNSIGNED] += 1
    elif verdict == tvmav.BAD_SIGNATURE or verdict == tvmav.NO_KEY:   # NO_KEY: no key set
        ls[LS_SIGNATURE] += 1
    else:                            # BAD_CRC, MISMATCH (a setpoint not of n joints), or
        ls[LS_BAD] += 1              # NOT_FRAME (not MAVLink 2: the rest is dropped)
    return BAD


def setpoint_seq(link):
    """The sequence number of the setpoint in link.pay (30 bits, as the FIFO keeps it)."""
    import tvude_mav

    return tvmav.get(link.pay, tvude_mav.ARM_SETPOINT_SEQ, fw_link.C_I) & fw_link.SEQ_MASK
