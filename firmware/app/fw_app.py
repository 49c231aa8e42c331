"""The firmware's control loop: one cycle per tick of the hardware layer.

A cycle (the hard path, every tick, heap locked with the C core):
  1. the tick; the hardware layer hands over the CAN frames received (drives.on_frame), and
     every feedback frame is unpacked in one call (drives.take);
  2. the host link drained (tvmav.drain, one C call: each frame's CRC, signature and replay
     window checked, setpoints queued in the FIFO; commands applied here: the only parsing),
     one setpoint taken from the FIFO (tvmav.pop);
  3. supervision: the watchdog's ages, drive faults, STOP, the state machine;
  4. the step (the C core) for the state, or zero / the safe torques;
  5. the command frames packed and sent; 6. loop statistics.
At a lower rate, TELEMETRY_DECIMATION cycles apart: the telemetry datagram (every cycle in the
rig). On transitions only: enable/disable frames.

Watchdog bounds, in cycles, from the generated bus codec (tvude_bus; codegen/watchdog.py: a
time or a least number of cycles, whichever is longer, at the build's rate): a setpoint older
than SETPOINT_CYCLES, or a drive whose feedback is missing for FEEDBACK_CYCLES (each drive's
own age, fw_feedback: a frame late by less than that, on any drive, keeps tracking), puts
TRACKING/ARMED into HOLD on that cycle; HOLD holds the last good setpoint (zero velocity and
acceleration: the core's gravity compensation and damping act); a drive's feedback missing
for FEEDBACK_LOST_CYCLES in HOLD is a
FAULT. A drive fault bit, a STOP frame, or a non-finite value is a FAULT, latched until RESET;
the torques are then the core's safe state (gravity compensation with damping), zero after a
STOP. A stuck encoder (fw_feedback.StuckEncoder; in C, tvude.Feedback) is a FAULT with the
drives disabled: the loop is open, so their holding brakes hold the arm instead of torques
computed from a frozen position.
"""

import gc
from array import array

import micropython
import tvude_params as prm
from fw_build import PERIOD_US, RATE_HZ, TELEMETRY_DECIMATION, N
from fw_control import BAD_INPUT, BAD_OUTPUT, MODES, NATIVE, SAFE, Control
from fw_drives import RT_SEEN, Drives
from fw_feedback import Feedback
from fw_link import (
    BAD,
    COMMAND,
    HEARTBEAT,
    NONE,
    NONFINITE,
    PARAM_LIST,
    PARAM_READ,
    PARAM_SET,
    SEQ_MASK,
    Link,
    tvmav,
)
from fw_stats import Stats
from micropython import const
from tvude_bus import (
    FEEDBACK_CYCLES,
    FEEDBACK_LOST_CYCLES,
    HOST_LOST_CYCLES,
    SETPOINT_CYCLES,
    pack_cmd_all,
)
from tvude_mav import (
    ARM_CMD_COMPLIANT,
    ARM_CMD_HOLD,
    ARM_CMD_RESET,
    ARM_CMD_SET_CONTROLLER,
    ARM_SETPOINT_Q_DES,
    ARM_SETPOINT_Q_DES_T,
    ARM_SETPOINT_QD_DES,
    ARM_SETPOINT_QD_DES_T,
    ARM_SETPOINT_QDD_DES,
    ARM_SETPOINT_QDD_DES_T,
    ARM_SETPOINT_SEQ,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_RESULT_UNSUPPORTED,
    MAV_SEVERITY_WARNING,
    MAV_STATE_ACTIVE,
    MAV_STATE_CRITICAL,
    MAV_STATE_STANDBY,
    PARAM_REQUEST_READ_PARAM_ID,
    PARAM_SET_PARAM_ID,
    PARAM_SET_PARAM_VALUE,
)
from tvude_states import (
    ARMED,
    BOOT,
    FAULT,
    HOLD,
    IDLE,
    R_ALLOC,
    R_BAD_FRAME,
    R_BAD_LINK,
    R_DRIVE_FAULT,
    R_ENCODER_STUCK,
    R_FEEDBACK_LOST,
    R_FEEDBACK_TIMEOUT,
    R_HOST_LOST,
    R_LIMIT,
    R_NONFINITE,
    R_OVERRUN,
    R_SETPOINT_TIMEOUT,
    R_STOP,
    R_SUPERVISOR,
    R_UNKNOWN_FRAME,
    TRACKING,
)

AGE_CAP = const(1 << 20)
FIFO = const(32)             # setpoints buffered (one consumed a cycle)
FIFO_EMPTY = tvmav.FIFO_EMPTY
FIFO_OUTSIDE = tvmav.FIFO_OUTSIDE
PARAMS_PER_CYCLE = const(4)  # PARAM_VALUEs a cycle while a list is streamed
C_F = const(102)             # ord("f")
C_I = const(73)              # ord("I")
# a setpoint's q_des, qd_des, qdd_des: three arrays of the same length and wire type (the
# dialect's: float32), back to back; tvmav.push converts them into the FIFO's doubles
SP_STRIDE = ARM_SETPOINT_QD_DES - ARM_SETPOINT_Q_DES
if ARM_SETPOINT_QDD_DES - ARM_SETPOINT_QD_DES != SP_STRIDE:
    raise ImportError("ARM_SETPOINT: q_des, qd_des, qdd_des not evenly spaced")
if not ARM_SETPOINT_Q_DES_T == ARM_SETPOINT_QD_DES_T == ARM_SETPOINT_QDD_DES_T:
    raise ImportError("ARM_SETPOINT: q_des, qd_des, qdd_des of different wire types")
# STATUSTEXTs (severity WARNING) of a refused PARAM_SET; constants: nothing is formatted
T_UNKNOWN = b"PARAM_SET refused: unknown id"
T_RANGE = b"PARAM_SET refused: out of range"
T_BOUND = b"PARAM_SET refused: above the stability bound"
T_LIVE = b"PARAM_SET refused: not live, IDLE only"
T_CORE = b"PARAM_SET refused by the core's check"
T_COMPLIANT = b"PARAM_SET refused: compliant reaction on"


STEP_FAILED = SAFE | BAD_INPUT | BAD_OUTPUT   # a step's status: the core gave safe torques
heap_lock = micropython.heap_lock
heap_unlock = micropython.heap_unlock
PARAM_COUNT = prm.COUNT
pop = tvmav.pop
drain = tvmav.drain
outside = tvmav.outside


class App:
    def __init__(self, hw):
        self.hw = hw
        n = N
        self.n = n
        self.link = Link(n, hw, getattr(hw, "key", None), getattr(hw, "timestamp", None))
        self.q = self.link.q
        self.qd = self.link.qd
        self.tau = self.link.tau
        self.control = Control(n)
        self.drives = Drives(hw, n, self.q, self.qd)
        self.stats = Stats(PERIOD_US)
        self.feedback = Feedback(self.drives.fb_of, self.drives.cmd_of, prm.ENC_SHIFT,
                                 prm.ENC_KB, prm.ENC_A, prm.ENC_VMAX, prm.ENC_DT_MAX)
        # slices are stored through memoryviews: an array's own slice store allocates a slice
        # object, a memoryview's does not (MP_TYPE_FLAG_SUBSCR_ALLOWS_STACK_SLICE)
        self.sp = memoryview(array("d", [0.0] * (3 * n)))      # the setpoint in use
        mv = self.sp
        self.q_des = mv[0:n]
        self.qd_des = mv[n:2 * n]
        self.qdd_des = mv[2 * n:3 * n]
        self.hold = memoryview(array("d", [0.0] * n))   # the position held in ARMED and HOLD
        self.zero = self.control.zero
        # the setpoint stream's FIFO (tvmav.push, tvmav.pop): FIFO slots of 3n doubles, their
        # sequence numbers, [head, queued, FIFO]; what push converts, from where in the payload
        self.ring = array("d", [0.0] * (FIFO * 3 * n))
        self.seqs = array("i", [0] * FIFO)
        self.fifo = array("i", [0, 0, FIFO])
        self.sp_layout = bytes((ARM_SETPOINT_Q_DES, n, ARM_SETPOINT_Q_DES_T, SP_STRIDE, 3,
                                ARM_SETPOINT_SEQ, C_I))
        self.link.queue_into(self.fifo, self.ring, self.seqs, self.sp_layout)
        # where the link's datagrams come from: a socket the C drain reads itself (the
        # Teensy's), else the layer's link_recv (a bound method made once)
        self.link_src = getattr(hw, "link_source", None) or hw.link_recv
        self.link_ctx = self.link.ctx
        self.q_min = prm.Q_MIN           # the joint limits, looked up once
        self.q_max = prm.Q_MAX
        # pop's six buffers in one tuple (the loop's pop(ctx, bounded): two arguments)
        self.pop_ctx = (self.fifo, self.ring, self.seqs, self.sp, self.q_min, self.q_max)
        # the PARAM table: the core's flat vector, a candidate for PARAM_SET, the values
        # before the compliant reaction
        # (memoryviews: an array's own slice store allocates a slice object)
        self.params = memoryview(array("d", [0.0] * prm.COUNT))
        self.control.get_params(self.params)
        self.cand = memoryview(array("d", self.params))
        self.saved = memoryview(array("d", self.params))
        pv = self.params
        self.p_kappa = pv[prm.KAPPA_AT:prm.KAPPA_AT + n]
        self.p_kappa_max = pv[prm.KAPPA_MAX_AT:prm.KAPPA_MAX_AT + n]
        self.p_lam = pv[prm.LAM_AT:prm.LAM_AT + n]
        self.p_kp = pv[prm.KP_AT:prm.KP_AT + n]
        self.compliant = False
        self.listing = prm.COUNT      # the next PARAM_VALUE of a list (COUNT: none)
        self.controller = 0
        self.state = BOOT
        self.reason = 0
        self.events = 0
        self.cycle = 0
        self.sp_age = AGE_CAP
        self.fb_age = AGE_CAP
        self.host_age = AGE_CAP
        self.have_setpoint = False
        self.seq = 0
        # the heap is locked in the loop when nothing in it allocates: the C core, and a
        # codec that passes the probe
        self.lock = NATIVE and self.drives.allocation_free()
        self.routed = self.drives.routed   # [RT_SEEN]: the joints whose feedback came
        # the hardware layer's per-cycle hooks, None where it has nothing to do there
        self.learn_peer = getattr(hw, "learn_peer", None)
        self.cycle_done = getattr(hw, "cycle_done", None)
        # the core's step on the loop's buffers, bound once (Control.bind): TRACKING's on the
        # setpoint in use, ARMED's and HOLD's on the position held
        self.track_step = self.control.bind(self.q, self.qd, self.q_des, self.qd_des,
                                            self.qdd_des, self.tau)
        self.hold_step = self.control.bind(self.q, self.qd, self.hold, self.zero, self.zero,
                                           self.tau)
        self.mem_at_start = 0
        self.allocated = 0

    # --- the host link -------------------------------------------------------------
    def _drain_link(self):
        """Every datagram waiting (cycle_once makes the first call itself)."""
        kind = drain(self.link_src, self.link_ctx)
        if kind != NONE:
            self._link_frames(kind)

    def _link_frames(self, kind):
        """The frames the C drain hands back, one at a time, until none is waiting:
        setpoints are queued there; what else needs the application comes here."""
        link = self.link
        src = self.link_src
        while kind != NONE:
            if kind == BAD:              # refused, or a setpoint the full FIFO dropped
                self.events |= R_BAD_LINK
            elif kind == NONFINITE:      # a NaN or an infinity in a setpoint
                self._fault(R_NONFINITE)
            elif kind == HEARTBEAT:
                if self.host_age >= HOST_LOST_CYCLES:
                    self._heartbeat()    # a host (back) on the link: it need not wait 1 s
                self.host_age = 0
            elif kind == COMMAND:
                cmd = link.command()
                link.ack(cmd, self._command(cmd, link.command_arg()))
            elif kind == PARAM_SET:
                self._param_set()
            elif kind == PARAM_READ:
                i = link.read_index()
                if i < 0:
                    i = tvmav.find(prm.IDS, link.pay, PARAM_REQUEST_READ_PARAM_ID)
                if 0 <= i < prm.COUNT:
                    link.param_value(prm.IDS, self.params, i, prm.COUNT)
            elif kind == PARAM_LIST:
                self.listing = 0
            kind = drain(src, self.link_ctx)

    def _take_setpoint(self):
        """One setpoint a cycle from the FIFO (in every state: HOLD drains it unused)."""
        s = self.state
        self._took(pop(self.fifo, self.ring, self.seqs, self.sp,
                       self.q_min if s == TRACKING or s == ARMED else None, self.q_max))

    def _took(self, seq):
        """What pop() said (cycle_once pops inline): a setpoint's sequence number, none, or
        one beyond a joint limit (not applied: HOLD, and it is taken off unused)."""
        if seq == FIFO_EMPTY:
            return
        if seq == FIFO_OUTSIDE:
            self._hold(R_LIMIT)
            seq = pop(self.fifo, self.ring, self.seqs, self.sp, None, None)
        self.seq = seq
        self.sp_age = 0
        self.have_setpoint = True

    def _flush_setpoints(self):
        self.fifo[0] = 0
        self.fifo[1] = 0

    def _command(self, code, arg):
        """A COMMAND_LONG: its MAV_RESULT."""
        s = self.state
        if code == MAV_CMD_COMPONENT_ARM_DISARM:
            if arg == 1:
                if (s == IDLE or s == HOLD or s == ARMED) and self.fb_age < FEEDBACK_CYCLES \
                        and not self.drives.faults:
                    self.hold[:] = self.q
                    self.have_setpoint = False
                    self._flush_setpoints()
                    self.reason = 0
                    self._enter(ARMED)
                    return MAV_RESULT_ACCEPTED
                return MAV_RESULT_TEMPORARILY_REJECTED
            if arg == 0:
                if s == ARMED or s == TRACKING or s == HOLD:
                    self.reason = 0
                    self._flush_setpoints()
                    self._enter(IDLE)
                return MAV_RESULT_ACCEPTED if self.state == IDLE \
                    else MAV_RESULT_TEMPORARILY_REJECTED
            return MAV_RESULT_DENIED
        if code == ARM_CMD_RESET:
            if s == FAULT or s == HOLD or s == IDLE:
                self.control.reset()
                self.drives.clear_faults()
                self.reason = 0
                self.have_setpoint = False
                self._flush_setpoints()
                self._enter(IDLE)
                return MAV_RESULT_ACCEPTED
            return MAV_RESULT_TEMPORARILY_REJECTED
        if code == ARM_CMD_SET_CONTROLLER:
            if arg < 0 or arg >= len(MODES):
                return MAV_RESULT_DENIED
            if s == IDLE or s == ARMED or s == HOLD or s == BOOT:
                self.control.set_mode(MODES[arg])
                self.controller = arg
                return MAV_RESULT_ACCEPTED
            return MAV_RESULT_TEMPORARILY_REJECTED
        if code == ARM_CMD_HOLD:
            if s == ARMED or s == TRACKING:
                self._hold(R_SUPERVISOR)
            return MAV_RESULT_ACCEPTED if self.state == HOLD else \
                MAV_RESULT_TEMPORARILY_REJECTED
        if code == ARM_CMD_COMPLIANT:
            if arg != 0 and arg != 1:
                return MAV_RESULT_DENIED
            self._set_compliant(arg == 1)
            return MAV_RESULT_ACCEPTED
        return MAV_RESULT_UNSUPPORTED

    def _set_compliant(self, on):
        """The compliant reaction: κ pinned to κ_min (κ_max = κ, λ = 0), PD's K_p = 0: the
        model's feedforward and damping only. Off: the gains from before."""
        if on == self.compliant:
            return
        if on:
            self.saved[:] = self.params
            self.p_kappa_max[:] = self.p_kappa
            self.p_lam[:] = self.zero
            self.p_kp[:] = self.zero
        else:
            self.params[:] = self.saved
        self.compliant = on
        self.control.set_params(self.params)

    def _param_set(self):
        link = self.link
        i = tvmav.find(prm.IDS, link.pay, PARAM_SET_PARAM_ID)
        if i < 0:
            link.statustext(MAV_SEVERITY_WARNING, T_UNKNOWN)
            return
        cand = self.cand
        cand[:] = self.params
        tvmav.getf(link.pay, PARAM_SET_PARAM_VALUE, cand, i, 1, C_F)
        why = None
        if not prm.LIVE[i] and self.state != IDLE and self.state != BOOT:
            why = T_LIVE
        elif not tvmav.within(cand, i, prm.LOW, prm.HIGH):
            why = T_RANGE
        elif not tvmav.within(cand, i, prm.LOW, prm.CEILING):
            why = T_BOUND
        elif self.compliant:
            why = T_COMPLIANT
        elif self.control.set_params(cand) != 0:
            why = T_CORE
        if why is None:
            self.params[:] = cand
        # accepted: the value now; refused: the old one, and why
        link.param_value(prm.IDS, self.params, i, prm.COUNT)
        if why is not None:
            link.statustext(MAV_SEVERITY_WARNING, why)

    # --- the state machine ---------------------------------------------------------
    def _enter(self, state):
        was = self.state
        self.state = state
        on = state == ARMED or state == TRACKING or state == HOLD
        if on != (was == ARMED or was == TRACKING or was == HOLD):
            self.drives.send_enable(on)

    def _fault(self, why):
        self.reason |= why
        if self.state != FAULT:
            self.state = FAULT   # the drives stay enabled: they take the safe torques

    def _hold(self, why):
        self.reason |= why
        if self.have_setpoint:
            self.hold[:] = self.q_des
        self.state = HOLD

    def _supervise(self):
        d = self.drives
        if d.events_unknown or d.events_malformed:   # this cycle's; read once, so cleared
            if d.events_unknown:
                self.events |= R_UNKNOWN_FRAME
            if d.events_malformed:
                self.events |= R_BAD_FRAME
            d.events_unknown = 0
            d.events_malformed = 0
        if d.stop:
            self._fault(R_STOP)
        if d.faults:
            self._fault(R_DRIVE_FAULT)
        s = self.state
        if self.feedback.stuck >= 0 and (s == ARMED or s == TRACKING or s == HOLD):
            self._fault(R_ENCODER_STUCK)
            d.send_enable(False)         # open the loop: the drives' brakes hold the arm
            s = FAULT
        if (s == ARMED or s == TRACKING) and self.host_age >= HOST_LOST_CYCLES:
            self._hold(R_HOST_LOST)
            s = HOLD
        if (s == ARMED or s == TRACKING) and outside(self.q, self.q_min, self.q_max) >= 0:
            self._hold(R_LIMIT)          # the measured position beyond a joint limit
            s = HOLD
        if s == BOOT:
            self._enter(IDLE)
        elif s == ARMED:
            if self.fb_age >= FEEDBACK_CYCLES:
                self._hold(R_FEEDBACK_TIMEOUT)
            elif self.sp_age == 0:       # a setpoint arrived in this cycle's link drain
                self.state = TRACKING
        elif s == TRACKING:
            if self.fb_age >= FEEDBACK_CYCLES:
                self._hold(R_FEEDBACK_TIMEOUT)
            elif self.sp_age >= SETPOINT_CYCLES:
                self._hold(R_SETPOINT_TIMEOUT)
        elif s == HOLD:
            if self.fb_age >= FEEDBACK_LOST_CYCLES:
                self._fault(R_FEEDBACK_LOST)

    def _torques(self):
        s = self.state
        c = self.control
        tau = self.tau
        if s == TRACKING:               # the core's step itself (Control.step's), bound
            status = self.track_step()
            c.status = status
        elif s == ARMED or s == HOLD:
            status = self.hold_step()
            c.status = status
        elif s == FAULT and not (self.reason & R_STOP):
            c.safe(self.q, self.qd, tau)
            return
        else:
            tau[:] = self.zero
            return
        if status & STEP_FAILED:
            self._fault(R_NONFINITE)  # the core already gave its safe torques

    def _heartbeat(self):
        s = self.state
        armed = s == ARMED or s == TRACKING or s == HOLD
        status = MAV_STATE_ACTIVE if armed else (MAV_STATE_CRITICAL if s == FAULT
                                                 else MAV_STATE_STANDBY)
        self.link.heartbeat(s, MAV_MODE_FLAG_SAFETY_ARMED if armed else 0, status)

    # --- one cycle -------------------------------------------------------------------
    # The hot path keeps its objects in locals and calls a method only where the work is
    # (on this port a bytecode call costs ~740 M7 instructions, an attribute ~150).
    def cycle_once(self):
        """One control cycle after the tick (the frames of the cycle already dispatched;
        the statistics' tick taken: its time runs from there to stats.done())."""
        drives = self.drives
        if drives.pending:               # frames left to unpack (no C router)
            drives.take()
        # the watchdog's ages, before the link is read: the oldest drive's feedback, cycles
        # since a setpoint and since the host's HEARTBEAT; the stuck-encoder test on this
        # cycle's frames (one C call, tvude.Feedback)
        routed = self.routed
        self.fb_age = self.feedback.update(routed[RT_SEEN])
        if self.sp_age < AGE_CAP:
            self.sp_age += 1
        if self.host_age < AGE_CAP:
            self.host_age += 1
        # the host link: setpoints queued in C (tvmav.drain); anything else comes back
        kind = drain(self.link_src, self.link_ctx)
        if kind != NONE:
            self._link_frames(kind)
        # one setpoint from the FIFO (self._take_setpoint, inline), within the joint limits
        # when it is to be applied
        s = self.state
        seq = pop(self.pop_ctx, s == TRACKING or s == ARMED)
        if seq >= 0:
            self.seq = seq
            self.sp_age = 0
            self.have_setpoint = True
        elif seq != FIFO_EMPTY:
            self._took(seq)
        self._supervise()
        tau = self.tau
        if self.state == TRACKING:       # _torques' first case inline: the bound step
            status = self.track_step()
            self.control.status = status
            if status & STEP_FAILED:
                self._fault(R_NONFINITE)  # the core already gave its safe torques
        else:
            self._torques()
        hw = self.hw
        k = hw.k                         # the tick's number (the rig's cycle k)
        # the commands (drives.send_torques, inline): packed by the codec, handed over at once
        pack_cmd_all(drives.cmd_all, tau, k & 0xFF)
        drives.send_all(drives.bus_of, drives.cmd_id, drives.cmd_of)
        link = self.link
        cycle = self.cycle
        if cycle % TELEMETRY_DECIMATION == 0:
            c = self.control
            c.diagnostics()
            link.telemetry(k & SEQ_MASK, PERIOD_US, self.seq, self.fifo[1], self.state,
                           self.controller, self.reason | self.events, c.status, self.stats,
                           drives.faults, drives.fault_joints, c.e, c.d_hat, c.kappa)
        if cycle % RATE_HZ == 0:
            self._heartbeat()
        if self.listing < PARAM_COUNT:
            self._list_params()
        if link.tx_n:
            link.flush(hw)
        if self.cycle_done is not None:
            self.cycle_done()
        self.stats.done()
        routed[RT_SEEN] = 0               # drives.new_cycle() (its events: _supervise)
        self.events = 0
        self.cycle = (cycle + 1) & SEQ_MASK

    def _list_params(self):
        """PARAMS_PER_CYCLE PARAM_VALUEs of the list being streamed."""
        link = self.link
        for _ in range(PARAMS_PER_CYCLE):
            link.param_value(prm.IDS, self.params, self.listing, PARAM_COUNT)
            self.listing += 1
            if self.listing >= PARAM_COUNT:
                break

    def run(self, cycles=-1):
        """Run until the hardware layer stops (or `cycles` cycles). Returns the cycle count.

        With the C core the heap is locked around the tick and the cycle (one lock: the
        hardware layer's learn_peer, which may allocate, runs unlocked between them where it
        has one): anything that allocates raises MemoryError there, which is a FAULT
        (R_ALLOC), not a GC pause later. gc.mem_alloc() is sampled when the host link is up
        and at the end (self.allocated)."""
        hw = self.hw
        drives = self.drives
        wait_tick = hw.wait_tick
        learn_peer = self.learn_peer
        stats_tick = self.stats.tick
        cycle_once = self.cycle_once
        gc.collect()
        lock = self.lock
        if lock:
            gc.disable()   # so that an allocation shows in gc.mem_alloc() as well
        sampled = False
        done = 0
        while cycles < 0 or done < cycles:
            ticked = False
            if lock:
                heap_lock()
            try:
                missed = wait_tick(drives)
                ticked = True
                if missed < 0:
                    if lock:
                        heap_unlock()
                    break
                if learn_peer is not None:
                    if lock:
                        heap_unlock()
                    learn_peer()          # may allocate (a new client): outside the lock
                    if lock:
                        heap_lock()
                if not sampled and hw.peer is not None:
                    self.mem_at_start = gc.mem_alloc()
                    sampled = True
                stats_tick(hw.tick_us, missed)
                if missed:
                    self.events |= R_OVERRUN
                cycle_once()
                if lock:
                    heap_unlock()
            except MemoryError:
                heap_unlock()
                self._alloc_fault()
                lock = False
                if not ticked:            # in the tick: the cycle runs on, unlocked
                    if learn_peer is not None:
                        learn_peer()
                    stats_tick(hw.tick_us, 0)
                cycle_once()              # (again) unlocked: the safe torques and DONE go out
            done += 1
        self.allocated = gc.mem_alloc() - self.mem_at_start if sampled else -1
        gc.enable()
        return done

    def _alloc_fault(self):
        # something in the loop allocated: a firmware bug. FAULT, and on unlocked
        self.lock = False
        self._fault(R_ALLOC)

    def summary(self):
        """One line for stdout at exit: the counters the tests and the rig read."""
        d = self.drives
        st = self.stats
        return (f"tvude-fw: cycles={self.cycle} state={self.state} reason=0x{self.reason:x} "
                f"unknown_frames={d.unknown} malformed_frames={d.malformed} "
                f"bad_bus_datagrams={self.hw.bad_datagrams} bad_link={self.link.bad} "
                f"rejected_unsigned={self.link.rejected_unsigned} "
                f"rejected_signature={self.link.rejected_signature} "
                f"rejected_replay={self.link.rejected_replay} "
                f"native={int(NATIVE)} heap_locked={int(self.lock)} allocated={self.allocated} "
                f"max_exec_us={st.max_exec} overruns={st.overruns}")

