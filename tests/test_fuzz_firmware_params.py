"""Fuzzing the firmware's PARAM handler for real (the unix firmware in the test rig, as
test_fuzz_firmware.py): validly signed PARAM_SETs with random ids (unknown, 16 bytes without
a NUL, a known id with bytes after its NUL, read-only ones while ARMED), values (NaN, ±inf,
denormals, huge, negative, at and just above the stability ceiling) and types. The oracle is
the ParamTable spec (codegen/param_service.param_entries: ids, ranges, live; the stability
ceilings of codegen/gains.py rounded up to a float32; ControllerParams.validate for the
core's own check): each is applied and echoed in PARAM_VALUE with that value, or refused
with the old value echoed and a STATUSTEXT saying why (docs/link.md, "Parameters")."""

from __future__ import annotations

import math

import numpy as np
from fw_fixtures import robot_and_params
from hypothesis import given
from hypothesis import strategies as st
from test_fuzz_firmware import BUDGET, KEY, M, Session, _event, _pack, micropython  # noqa: F401
from tvude.codegen.errors import ModelError
from tvude.codegen.gains import stability_settings
from tvude.codegen.param_service import float32_up, param_entries, stability_ceilings
from tvude.codegen.params import ControllerParams

T_UNKNOWN = "PARAM_SET refused: unknown id"
T_RANGE = "PARAM_SET refused: out of range"
T_BOUND = "PARAM_SET refused: above the stability bound"
T_LIVE = "PARAM_SET refused: not live, IDLE only"
T_CORE = "PARAM_SET refused by the core's check"


def table():
    robot, params = robot_and_params()
    entries = param_entries(robot, params)
    ceil = stability_ceilings(robot, params, stability_settings(robot))
    for e in entries:
        c = ceil.get(e["name"])
        e["ceiling"] = min(e["high"], float32_up(c[e["joint"]])) if c is not None \
            else e["high"]
    return entries


ENTRIES = table()
IDS = [e["id"].encode().ljust(16, b"\0") for e in ENTRIES]


def f32(x: float) -> float:
    return float(np.float32(x))


@st.composite
def param_id(draw) -> bytes:
    known = draw(st.sampled_from(IDS))
    return draw(st.one_of(
        st.just(known), st.just(known),
        st.just(known.rstrip(b"\0")[:-1]),                           # a prefix
        st.just(known.rstrip(b"\0").lower()),
        st.builds(lambda junk: (known.rstrip(b"\0") + b"\0" + junk)[:16],
                  st.binary(min_size=1, max_size=8)),                # bytes after the NUL
        st.binary(min_size=16, max_size=16).map(lambda b: bytes(x or 1 for x in b)),
        st.binary(max_size=16)))


@st.composite
def param_value(draw, pid: bytes) -> float:
    i = IDS.index(pid) if pid in IDS else 0
    e = ENTRIES[i]
    near = [e["value"], e["ceiling"], e["high"], e["low"]]
    specials = [f32(x) for x in near if math.isfinite(x)]
    specials += [float(np.nextafter(np.float32(x), np.float32(np.inf))) for x in near
                 if math.isfinite(x) and abs(x) < 3e38]
    return draw(st.one_of(
        st.sampled_from(specials),
        st.sampled_from([0.0, -0.0, 1.0, 0.5, -1.0, 1e-30, 1e-31, 1e-45, 3.4e38, -3.4e38,
                         math.inf, -math.inf, math.nan]),
        st.floats(width=32)))


@st.composite
def param_set(draw) -> tuple[bytes, float, int]:
    pid = draw(param_id())
    return pid, draw(param_value(pid)), draw(st.integers(0, 255))


class ParamSession(Session):
    """The firmware IDLE or ARMED; the PARAM table beside it (the spec)."""

    def __init__(self, mp: str):
        super().__init__(mp)
        self.table = [e["value"] for e in ENTRIES]   # the core's doubles
        self.state = "IDLE"

    def param_set(self, f: dict, values: list, texts: list) -> None:
        pid = bytes(f["param_id"]).ljust(16, b"\0")
        if pid not in IDS:
            _event(T_UNKNOWN)
            texts.append(T_UNKNOWN)
            return
        i = IDS.index(pid)
        e = ENTRIES[i]
        v = f["param_value"]
        why = None
        if not e["live"] and self.state not in ("IDLE", "BOOT"):
            why = T_LIVE
        elif not (math.isfinite(v) and e["low"] <= v <= e["high"]):
            why = T_RANGE
        elif not v <= e["ceiling"]:
            why = T_BOUND
        else:
            cand = list(self.table)
            cand[i] = v
            robot, _ = robot_and_params()
            try:
                ControllerParams(robot.n, np.array(cand)).validate()
            except ModelError:
                why = T_CORE
        _event(why or "applied")
        if why is None:
            self.table[i] = v
        values.append((i, f32(self.table[i])))
        if why is not None:
            texts.append(why)

    def send_sets(self, sets) -> None:
        datagrams = []
        for pid, value, kind in sets:
            self.driver_ts += 1
            datagrams.append(_pack(M.MAVLink_param_set_message(1, 1, pid, value, kind), KEY,
                                   ts=self.driver_ts))
        tel = self.cycle(datagrams)
        self.state = tel.state


@BUDGET
@given(armed=st.booleans(), cycles=st.lists(st.lists(param_set(), min_size=1, max_size=4),
                                            min_size=1, max_size=12))
def test_fuzz_param_set(micropython, armed, cycles):  # noqa: F811
    s = ParamSession(micropython)
    try:
        s.rig.pending = []
        assert s.cycle([s.driver_heartbeat()]).state == "IDLE"
        if armed:
            s.arming = True
            s.state = s.cycle([s.driver_command(400, 1.0)]).state
            s.arming = False
            assert s.state == "ARMED"
        for sets in cycles:
            s.send_sets(sets)
    finally:
        summary = s.close()
    assert summary["heap_locked"] == "1" and summary["allocated"] == "0", summary


def test_found_a_value_at_the_ceiling_is_applied(micropython):  # noqa: F811
    """Found by test_fuzz_param_set: KAPPA_MAX_2 set to its ceiling exactly (the float32 the
    stability bound is rounded up to) was refused as above it: MicroPython had read the
    frozen ceiling's decimal an ulp low. At the ceiling: applied; one float32 above: not."""
    at = [(pid, e["ceiling"], 9) for pid, e in zip(IDS, ENTRIES, strict=True)
          if math.isfinite(e["ceiling"])]
    above = [(pid, float(np.nextafter(np.float32(v), np.float32(np.inf))), k)
             for pid, v, k in at]
    assert len(at) >= 18   # kd, kappa_max, kappa per joint
    s = ParamSession(micropython)
    try:
        s.rig.pending = []
        s.cycle([s.driver_heartbeat()])
        for i in range(0, len(at), 4):
            s.send_sets(above[i:i + 4])
            s.send_sets(at[i:i + 4])
    finally:
        s.close()
    raised = [(pid, v) for pid, v, _ in at if ENTRIES[IDS.index(pid)]["name"] != "kappa"]
    assert all(s.table[IDS.index(pid)] == v for pid, v in raised)  # (κ may pass κ_max: refused)
