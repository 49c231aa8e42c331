"""A second client of `tvude sil`, in a process of its own, as a ground station watches:
pymavlink's mavutil.mavlink_connection to the service's address, its own (unsigned)
HEARTBEAT every 0.5 s so that the firmware serves it, nothing else sent. It counts what it
receives until the firmware, having tracked, is disarmed (IDLE again), or SECONDS at most,
and prints one JSON line.

    python tests/watch_client.py PORT SECONDS
"""

from __future__ import annotations

import importlib
import json
import sys
import time

from fw_names import State  # beside this script: the generated ARM_STATE


def dialect_connection(address: str):
    from pymavlink import mavutil
    from tvude.host.wire.mavlink_dialect import dialect

    mod = dialect()
    name = mod.__name__.rsplit(".", 1)[-1]
    for wire in ("v10", "v20"):
        package = importlib.import_module(f"pymavlink.dialects.{wire}")
        sys.modules.setdefault(f"pymavlink.dialects.{wire}.{name}", mod)
        setattr(package, name, mod)
    return mavutil.mavlink_connection(address, dialect=name, source_system=254,
                                      source_component=190)


def main(port: int, seconds: float) -> None:
    conn = dialect_connection(f"udpout:127.0.0.1:{port}")
    counts: dict[str, int] = {}
    states: set[int] = set()
    seqs: list[int] = []
    end = time.monotonic() + seconds
    beat = 0.0
    while time.monotonic() < end:
        if time.monotonic() - beat > 0.5:
            conn.mav.heartbeat_send(6, 8, 0, 0, 4)   # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
            beat = time.monotonic()
        msg = conn.recv_match(blocking=True, timeout=0.1)
        if msg is None or msg.get_srcSystem() != 1:
            continue
        kind = msg.get_type()
        counts[kind] = counts.get(kind, 0) + 1
        if kind == "ARM_STATUS":
            states.add(int(msg.state))
            if msg.state == State.IDLE and State.TRACKING in states:
                break
        elif kind == "ARM_JOINT_STATE":
            seqs.append(int(msg.setpoint_seq))
    print(json.dumps({"counts": counts, "states": sorted(states),
                      "seq_max": max(seqs) if seqs else None}), flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]), float(sys.argv[2]))
