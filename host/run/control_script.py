"""`tvude run`: connect, check the task, arm, stream the setpoints, watch, stop safely, log
(docs/run.md).

Order, so that nothing moves and nothing is written on bad input: the task is parsed and the
key read; the link connects (the firmware's HEARTBEAT within `--timeout`, else one line); the
first state gives the arm's position, from which the task is planned and checked; only then
the controller is selected and the arm armed. The stream keeps the firmware's buffer AHEAD
setpoints ahead of the one it applies, paced by the cycles it reports (not the wall clock).
"""

from __future__ import annotations

import gc
import sys
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tvude.codegen.errors import FirmwareError, LinkError, ModelError, OutputError, RigError
from tvude.codegen.names import CONTROLLERS

from . import supervisor as sv
from .runlog import Samples, Tlog, run_figure, run_metrics, write_json, write_parquet
from .tasks import parse_task, plan_task

AHEAD = 28              # setpoints queued ahead of the applied one (the FIFO holds 32; the
                        # contract's ~10 left a Python host on a loaded machine too little
                        # slack against the firmware's 5-cycle setpoint watchdog)
ARM_TIMEOUT = 3.0       # s for the firmware to report ARMED after the arm command
FIRST_STATE_TIMEOUT = 3.0  # s for the first ARM_JOINT_STATE after the HEARTBEAT
END_CYCLES = 20         # cycles held at the end before disarming
TAIL_REPORTS = 2        # telemetry reports the tail at rest lasts (beyond the end hold)


@dataclass
class RunOptions:
    task: str = "line"
    controller: str = "tvude"
    link: str | None = None          # None: --sil
    can: str | None = None
    key: str | None = None
    out: Path = Path("out/run")
    json: Path | None = None
    timeout: float = 3.0
    rate: float | None = None        # Hz; None: the config's controller rate
    max_cycles: int | None = None    # stop streaming after this many (tests)
    supervisor: dict = field(default_factory=dict)   # overrides of the config's [supervisor]
    on_state: object = None          # called with each ArmState while running (tests' hook)


@dataclass
class RunResult:
    status: str                      # done, stopped, interrupted, lost
    trip: sv.Trip | None
    samples: Samples
    transitions: list
    metrics: dict
    outputs: dict
    frames: int


def tail_cycles(decimation: int) -> int:
    """Setpoints at rest streamed after the task's last: the firmware reports one cycle in
    `decimation`, so the report that shows the last applied comes up to `decimation` - 1
    cycles after it; TAIL_REPORTS reports' worth, then the end hold, keep the firmware
    TRACKING (its setpoint watchdog quiet) until the host has seen it and commanded HOLD."""
    return TAIL_REPORTS * max(int(decimation), 1) + END_CYCLES


class Stream:
    """The setpoints to send: the plan, or after a stop the ramp to rest that replaced it;
    either followed by a tail at rest (its last setpoint, zero velocity and acceleration).
    `end` is the index of the last setpoint before the tail: applied, the run is complete."""

    def __init__(self, setpoints, tail: int = 0):
        self.q, self.qd, self.qdd = setpoints.q, setpoints.qd, setpoints.qdd
        self.t = setpoints.t
        self.T = self.t[1] - self.t[0] if len(self.t) > 1 else 1e-3
        self.sent = 0               # next index to send
        self.tail = tail
        self.end = len(self.q) - 1
        self._add_tail()

    def __len__(self) -> int:
        return len(self.q)

    def _add_tail(self) -> None:
        k = self.end
        rest = np.repeat(self.q[k:k + 1], self.tail, axis=0)
        zero = np.zeros_like(rest)
        self.q = np.vstack([self.q[:k + 1], rest])
        self.qd = np.vstack([self.qd[:k + 1], zero])
        self.qdd = np.vstack([self.qdd[:k + 1], zero])
        self.t = np.arange(len(self.q)) * self.T

    def replace_rest(self, q, qd, qdd) -> None:
        """From the next unsent setpoint on, these (a stop ramp), then the tail at rest."""
        k = self.sent
        self.q = np.vstack([self.q[:k], q])
        self.qd = np.vstack([self.qd[:k], qd])
        self.qdd = np.vstack([self.qdd[:k], qdd])
        self.end = len(self.q) - 1
        self._add_tail()


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _controller_rate(robot) -> float:
    rate = robot.config.sections.get("controller", {}).get("rate", 1000.0)
    return float(rate)


def execute(robot, opts: RunOptions, link_factory=None) -> RunResult:
    """The whole run. `link_factory(address, n, key, timeout, on_message)` makes the ArmLink
    (default host/wire/link.py's). --sil (no `opts.link`): the rig as `tvude sil`, a process of
    its own (SilProcess)."""
    from tvude.host.wire.link import ArmLink

    rate = opts.rate or _controller_rate(robot)
    if opts.controller not in CONTROLLERS:
        raise ModelError(f"controller '{opts.controller}' (known: "
                         f"{', '.join(CONTROLLERS)})")
    if opts.can == "rig" and opts.link is not None:
        raise ModelError("--can rig: the rig's bus, with --sil only (an arm's bus is "
                         "INTERFACE:CHANNEL, e.g. socketcan:can0)")
    if opts.can is not None and opts.can != "rig":
        from tvude.host.wire.can_watch import parse_spec

        parse_spec(opts.can)
    task = parse_task(opts.task, robot)
    cfg_table = dict(robot.config.sections.get("supervisor", {}) or {})
    cfg_table.update(opts.supervisor)
    cfg = sv.supervisor_config(cfg_table, f"{robot.config.path}: [supervisor]")
    key = _key(opts)
    link_factory = link_factory or ArmLink
    frames: list = []           # raw frames before the log folder exists (after connect)
    tlog: list = [None]

    def on_message(raw: bytes, t: float) -> None:
        if tlog[0] is None:
            frames.append((raw, t))
        else:
            tlog[0].frame(raw, t)

    with ExitStack() as stack:
        address = opts.link
        can_spec = opts.can
        if address is None:
            service = stack.enter_context(SilProcess(robot, key, opts.key))
            address = service.address
            if can_spec == "rig":
                can_spec = service.can
        # a rig just started may take longer than an arm to send its first HEARTBEAT
        timeout = opts.timeout if opts.link is not None else max(opts.timeout, SIL_CONNECT)
        link = stack.enter_context(link_factory(address, robot.n, key, timeout=timeout,
                                                on_message=on_message))
        link.connect()
        first, decimation = _first_state(link, address)
        ik_rate = rate
        setpoints = plan_task(task, robot, first.q[:robot.n], ik_rate)
        watch = None
        if can_spec:
            from tvude.host.wire.can_watch import DriveWatch, open_bus, watched_ids

            watch = DriveWatch(robot, rate, open_bus(can_spec, watched_ids(robot, rate)))
            stack.callback(watch.close)
        out = Path(opts.out)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"--out {out}: cannot write here: {exc.strerror or exc}") from None
        tlog[0] = Tlog(out / "run.tlog")
        stack.callback(tlog[0].close)
        for raw, t in frames:
            tlog[0].frame(raw, t)
        return _run(robot, opts, link, Stream(setpoints, tail_cycles(decimation)), cfg, rate,
                    watch, out, tlog[0])




def _key(opts: RunOptions) -> bytes:
    """The key of --key, else of the default file; --sil without either: a fresh key for this
    run only (the rig and this host are its only holders)."""
    import secrets

    from tvude.host.wire.link import DEFAULT_KEY, load_key

    if opts.key is not None:
        return load_key(opts.key)
    if DEFAULT_KEY.expanduser().is_file() or opts.link is not None:
        return load_key(DEFAULT_KEY)
    return secrets.token_bytes(32)


SIL_START = 900.0   # s for `tvude sil` to say it serves (it may build the firmware first)
SIL_CONNECT = 30.0  # s for its firmware's first HEARTBEAT after that (measured > 3 s, loaded)


class SilProcess:
    """`tvude sil` as a child process serving MAVLink on a free loopback port: the rig's
    Python and this host's do not share an interpreter lock (one process, the rig's thread
    would starve the setpoint stream). SIGTERM at the end (it exits 0)."""

    def __init__(self, robot, key: bytes, key_path: str | None):
        import os
        import tempfile

        from tvude.host.rig.firmware_rig import free_port

        self.port = free_port()
        self.address = f"udp:127.0.0.1:{self.port}"
        self._tmp = tempfile.TemporaryDirectory(prefix="tvude-run-sil-")
        if key_path is None:
            key_path = str(Path(self._tmp.name) / "mavlink.key")
            fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            with os.fdopen(fd, "w") as f:
                f.write(key.hex() + "\n")
        self.cmd = [sys.executable, "-m", "tvude.host.cli", "sil", "--mavlink",
                    f"udpin:127.0.0.1:{self.port}", "--key", str(key_path),
                    "--robot", str(robot.urdf_path)]
        if getattr(robot.config, "path", None):
            self.cmd += ["--config", str(robot.config.path)]
        self.proc = None
        self.can = None          # the rig's CAN bus, as `tvude sil` says it

    def __enter__(self) -> SilProcess:
        import subprocess

        _say("tvude run: starting the rig (tvude sil; the first time it builds the firmware)")
        self._err = open(Path(self._tmp.name) / "sil.err", "w+")  # noqa: SIM115
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, stderr=self._err,
                                     stdin=subprocess.DEVNULL, text=True)
        end = time.monotonic() + SIL_START
        while True:
            line = self.proc.stdout.readline()
            if "CAN bus is " in line:
                self.can = line.split("CAN bus is ", 1)[1].strip()
            if "serving MAVLink" in line:
                return self
            if not line or time.monotonic() > end:
                self.__exit__()
                raise RigError(f"--sil: the rig did not start: {self._last_error()}")

    def _last_error(self) -> str:
        self._err.seek(0)
        lines = [x for x in self._err.read().splitlines() if x.strip()]
        return lines[-1] if lines else "(no output)"

    def __exit__(self, *exc) -> None:
        import signal
        import subprocess

        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if hasattr(self, "_err"):
            self._err.close()
        self._tmp.cleanup()


def _first_state(link, address: str):
    """The arm's state, and the firmware's telemetry decimation: the cycles between two
    reports in a row (one lost on the way makes it larger: a longer tail, harmless)."""
    end = time.monotonic() + FIRST_STATE_TIMEOUT
    seen: list = []
    while time.monotonic() < end:
        link.heartbeat()
        seen += link.poll(0.05)
        if len(seen) >= 2:
            steps = [b.cycle - a.cycle for a, b in zip(seen, seen[1:], strict=False)
                     if b.cycle > a.cycle]
            if steps:
                return seen[-1], min(steps)
    if seen:
        raise LinkError(f"link {address}: one joint state but no second within "
                        f"{FIRST_STATE_TIMEOUT:g} s")
    raise LinkError(f"link {address}: HEARTBEAT but no joint state within "
                    f"{FIRST_STATE_TIMEOUT:g} s")


def _drain(link, limit: float = 2.0) -> None:
    """Read what waits on the link (the telemetry of every cycle since the last read): a
    COMMAND_ACK arriving behind a full socket buffer would be dropped by the kernel."""
    end = time.monotonic() + limit
    while link.poll(0.0) and time.monotonic() < end:
        pass


def _command(link, name: str, arg: float = 0) -> int:
    _drain(link)
    return link.command(name, arg)


def _run(robot, opts, link, stream: Stream, cfg, rate, watch, out: Path, tlog) -> RunResult:
    names = robot.joint_names
    n = robot.n
    clock = time.monotonic
    t0 = clock()
    lines: list[str] = []

    def log(tr: sv.Transition) -> None:
        line = (f"[{tr.time - t0:7.3f} s, cycle {tr.cycle}] {tr.before} → {tr.after}: "
                f"{tr.cause}")
        lines.append(line)
        _say(f"tvude run: {line}")

    from .collision_calibration import robot_calibration

    sup = sv.Supervisor(sv.Limits.of(robot), cfg, rate=rate, log=log, collision_calibration=
                        robot_calibration(robot, rate, opts.controller, cfg.collision.lowpass))
    samples = Samples(n)
    status = "done"
    tracking = False             # the firmware has applied a setpoint of ours
    applied = -1                 # the last of ours it reported applied
    sup.go(sv.ARMING, f"task {opts.task}, controller {opts.controller}", clock())
    # a full collection over every module's objects took 0.4 s here: longer than the buffer
    # ahead. The collector is off while streaming (what the loop allocates is freed by
    # reference counting; the states it keeps are kept anyway)
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        accepted = link.mav.MAV_RESULT_ACCEPTED
        result = _command(link, "controller", opts.controller)
        if result != accepted:
            raise FirmwareError(f"the firmware refused controller {opts.controller} "
                                f"(MAV_RESULT {result})")
        result = _command(link, "arm", 1)
        if result != accepted:
            raise FirmwareError(f"the firmware refused to arm (MAV_RESULT {result})")
        armed_by = clock() + ARM_TIMEOUT
        done_at = None
        acted = False
        last_progress = 0.0
        while True:
            now = clock()
            link.heartbeat()
            sup.tick(now)
            states = link.poll(0.001)
            if watch is not None and sup.state in (sv.RUNNING, sv.STOPPING):
                # the bus first: a drive's frame of a cycle is on it before the firmware's
                # telemetry of that cycle, so a drive fault is the drive watch's
                for j, faults in watch.poll():
                    sup.drive_frame(j, faults, now)
            if sup.state == sv.ARMING:
                up = [i for i, s in enumerate(states) if s.state in (sv.FW_ARMED,
                                                                     sv.FW_TRACKING)]
                if up:
                    s = states[up[0]]
                    sup.go(sv.RUNNING, f"firmware {sv.FW_STATE_NAMES[s.state]}", now, s.cycle)
                    states = states[up[0]:]
                else:
                    states = []
            if states:
                tracking = tracking or any(s.state == sv.FW_TRACKING for s in states)
                # the stream first: what keeps the firmware's buffer from running dry
                applied = _applied(states, stream, applied)
                if tracking or sup.state == sv.RUNNING:
                    _top_up(link, stream, sup, applied)
                idx = [min(max(s.setpoint_seq, 0), len(stream) - 1) for s in states]
                samples.add_batch(states, stream.q[idx], stream.qd[idx])
                if opts.on_state is not None:
                    for s in states:
                        opts.on_state(s)
                if tracking and applied >= stream.end and done_at is None and \
                        sup.state == sv.RUNNING:
                    # the task is complete (a TRACKING report at or past its last setpoint,
                    # the tail at rest still streaming): the firmware is told to hold before
                    # the tail runs out, so its setpoint watchdog stays quiet
                    done_at = now
                    sup.go(sv.DONE, "the task's last setpoint applied", now, states[-1].cycle)
                    _command(link, "hold")
                sup.observe_batch(states, now)
                if sup.state == sv.STOPPING and done_at is None and \
                        states[-1].state not in (sv.FW_ARMED, sv.FW_TRACKING):
                    # the firmware holds on its own before the ramp's end was seen: at rest
                    done_at = now
                    sup.go(sv.HELD, "the firmware holds (stop ramp not finished: "
                           f"{sv.FW_STATE_NAMES.get(states[-1].state, '?')})", now,
                           states[-1].cycle)
            if sup.state == sv.ARMING and now > armed_by:
                raise FirmwareError(f"the firmware did not arm within {ARM_TIMEOUT:g} s")
            if sup.trip is not None and not acted:
                acted, trip = True, sup.trip
                status = "lost" if trip.watch == "link" else "stopped"
                if trip.watch == "firmware" and "SETPOINT_TIMEOUT" in trip.cause and \
                        stream.sent < len(stream):
                    _say("tvude run: the host fell behind: the firmware's setpoint buffer ran "
                         f"dry with {len(stream) - stream.sent} setpoints still to send (a "
                         "loaded machine: run the rig slower, or on its own cores)")
                _react(link, trip, stream, sup, rate)
                if trip.reaction != "stop":
                    done_at = now
            if sup.state in (sv.RUNNING, sv.STOPPING) and states:
                _top_up(link, stream, sup, applied)
                if tracking and applied >= stream.end and done_at is None:
                    done_at = now
                    if sup.state == sv.RUNNING:
                        sup.go(sv.DONE, "the task's last setpoint applied", now,
                               states[-1].cycle)
                    else:
                        sup.go(sv.HELD, "at rest after the stop ramp", now, states[-1].cycle)
                    _command(link, "hold")
            if opts.max_cycles is not None and len(samples) >= opts.max_cycles and \
                    done_at is None:
                done_at = now
                sup.go(sv.DONE, f"max cycles {opts.max_cycles}", now)
                _command(link, "hold")
            if done_at is not None and (now - done_at > END_CYCLES / rate or
                                        sup.state == sv.LOST):
                break
            if now - last_progress > 0.2 and len(samples):
                last_progress = now
                _progress(samples, stream.end + 1, names)
    except KeyboardInterrupt:
        status = "interrupted"
        sup.go(sv.HELD, "interrupted (Ctrl-C): hold, then disarm", clock())
        _safe(link, "hold")
    finally:
        gc.unfreeze()
        gc.enable()
        if sup.state != sv.LOST:
            _safe(link, "disarm", 0)
        sup.go(sv.DISARMED, "disarmed" if sup.state != sv.LOST else "firmware lost",
               clock())
        sys.stderr.write("\n")
    outputs = _write(robot, opts, samples, _task_part(samples, stream.end), sup, lines, out)
    metrics = outputs.pop("_metrics")
    return RunResult(status, sup.trip, samples, sup.transitions, metrics, outputs,
                     tlog.frames)


def _safe(link, name: str, arg: float = 0) -> None:
    try:
        link.command(name, arg)
    except (LinkError, OSError):
        pass   # the firmware is gone: its own watchdog holds the arm


def _applied(states, stream: Stream, before: int) -> int:
    """The newest setpoint of ours the firmware reports applied: from its TRACKING states
    only (ARMED and HOLD report whatever they hold), never one not sent yet."""
    seqs = [s.setpoint_seq for s in states if s.state == sv.FW_TRACKING]
    if not seqs:
        return before
    return max(before, min(max(seqs), stream.sent - 1))


def _top_up(link, stream: Stream, sup: sv.Supervisor, applied: int) -> None:
    """Send until AHEAD setpoints are queued beyond the one applied."""
    while stream.sent < len(stream) and stream.sent <= applied + AHEAD:
        _send(link, stream, stream.sent, sup)


def _send(link, stream: Stream, seq: int, sup: sv.Supervisor) -> None:
    i = seq
    link.send_setpoint(seq, float(stream.t[i]), stream.q[i], stream.qd[i], stream.qdd[i])
    sup.setpoint_sent(stream.q[i], stream.qd[i])
    stream.sent = seq + 1


def _react(link, trip: sv.Trip, stream: Stream, sup: sv.Supervisor, rate: float) -> None:
    if trip.watch == "link":
        return   # nothing can be commanded: the firmware's HOST_LOST watchdog holds the arm
    if trip.reaction == "stop":
        k = max(stream.sent - 1, 0)
        q, qd, qdd = sv.stop_ramp(stream.q[k], stream.qd[k], sup.decel, rate,
                                  hold_cycles=END_CYCLES)
        stream.replace_rest(q, qd, qdd)
        return
    if trip.reaction == "compliant":
        _safe(link, "compliant", 1)
    _safe(link, "hold")


def _progress(samples: Samples, total: int, names) -> None:
    k = samples.last("setpoint_seq")
    e = np.asarray(samples.last("e"))[:len(names)]
    tau = np.asarray(samples.last("tau"))[:len(names)]
    j = int(np.argmax(np.abs(e)))
    jt = int(np.argmax(np.abs(tau)))
    frac = min(1.0, max(k, 0) / max(total - 1, 1))
    bar = "#" * int(20 * frac)
    sys.stderr.write(f"\r  [{bar:<20}] {100 * frac:5.1f}%  |e| max {1e3 * abs(e[j]):6.3f} mrad "
                     f"({names[j]})  |τ| max {abs(tau[jt]):6.2f} N·m ({names[jt]})   ")
    sys.stderr.flush()


def _task_part(samples: Samples, end: int) -> Samples:
    """The samples up to the first that reports a setpoint of the tail at rest (after `end`):
    what the metrics are computed over (the parquet and the figure keep them all)."""
    seq = samples.array("setpoint_seq") if len(samples) else np.zeros(0)
    past = np.flatnonzero(seq > end)
    k = int(past[0]) if past.size else len(samples)
    part = Samples(samples.n)
    part.add_batch(samples.states[:k], samples.q_des[:k], samples.qd_des[:k])
    return part


def _write(robot, opts, samples, task_part, sup, lines, out: Path) -> dict:
    names = robot.joint_names
    outputs = {"tlog": out / "run.tlog"}
    outputs["parquet"] = write_parquet(samples, names, out / "samples.parquet")
    write_json([{"time": t.time, "cycle": t.cycle, "from": t.before, "to": t.after,
                 "cause": t.cause} for t in sup.transitions], out / "transitions.json")
    outputs["transitions"] = out / "transitions.json"
    task_name = Path(opts.task).stem if opts.task.endswith(".toml") else opts.task.split(":")[0]
    settings = {"robot": robot.name, "task": opts.task, "controller": opts.controller,
                "rate_hz": sup.T and 1.0 / sup.T, "link": opts.link or "sil",
                "units": {"errors": "rad", "torques": "N.m", "times": "s"},
                "stopped_by": None if sup.trip is None else
                {"watch": sup.trip.watch, "reaction": sup.trip.reaction,
                 "cause": sup.trip.cause}}
    m = run_metrics(task_part, names, task_name, opts.controller, settings)
    outputs["metrics"] = write_json(m, out / "metrics.json")
    if opts.json:
        write_json(m, Path(opts.json))
    if len(samples):
        outputs["figure"] = run_figure(samples, names, out / "run.png",
                                       f"tvude run: {opts.task}, {opts.controller}")
    outputs["_metrics"] = m
    return outputs
