"""tvude.Feedback (firmware/usermod/modtvude.c: each drive's feedback age, the stuck-encoder
test; what they do: firmware/app/fw_feedback.py) in Python: the tests' oracle of it
(tests/test_firmware_feedback.py compares the two cycle by cycle, state() included;
tests/test_stuck_encoder_speed.py runs this one under CPython), and its stand-in under the
plain MicroPython interpreter, where the tests put this file in place of the application's
fw_feedback.py (fw_fixtures.plain_app): `Feedback` is PyFeedback here. The firmware never
imports it: every image has the C module.
"""

from array import array

from micropython import const

# Position: int32, little endian, from byte 0 of an FB frame; Torque: int16 from byte 0 of a
# CMD frame (codegen/bus.py LAYOUTS; the codec's unpack_fb reads the same bytes)
AGE_CAP = const(1 << 20)
SMALL = const(1 << 29)   # every product the encoder test forms stays below this
ROWS = const(10)         # state(): age, last, have, dt, dir, tau_ref, v, x, quantum, thr


def _drives(n):
    if n < 1 or n > 30:    # a bit mask of them is a small int
        raise ValueError("drives: 1 to 30")
    return n


class FeedbackAges:
    def __init__(self, n):
        self.n = _drives(n)
        self.all = (1 << n) - 1
        self.age = array("i", [AGE_CAP] * n)
        self.oldest = AGE_CAP

    def update(self, seen):
        """`seen`: the bit mask of the drives whose feedback arrived this cycle."""
        if seen == self.all and self.oldest == 0:
            return 0              # the usual cycle: every age 0 already
        age = self.age
        oldest = 0
        for j in range(self.n):
            if seen & (1 << j):
                a = 0
            else:
                a = age[j]
                if a < AGE_CAP:
                    a += 1
            age[j] = a
            if a > oldest:
                oldest = a
        self.oldest = oldest
        return oldest



def _torque(b):
    v = b[0] | (b[1] << 8)
    return v - 65536 if v & 0x8000 else v


class StuckEncoder:
    def __init__(self, fb_of, cmd_of, shift, kb, a, vmax, dt_max):
        """fb_of, cmd_of: each joint's last FB frame (fw_drives record) and its last CMD frame
        (the torque applied since); shift, kb, a, vmax, dt_max: tvude_params' ENC_*."""
        n = _drives(len(fb_of))
        if len(kb) != n or len(a) != n or len(vmax) != n or len(dt_max) != n:
            raise ValueError("kb, a, vmax, dt_max: a value per joint")
        if shift < 0 or shift > 20:
            raise ValueError("shift: 0 to 20")
        for frames, least in ((fb_of, 4), (cmd_of, 2)):
            if len(frames) != n:
                raise ValueError("fb_of, cmd_of: a frame per joint")
            for b in frames:
                if len(b) < least:
                    raise ValueError("a frame too short for its field")
        f = 1 << shift
        for j in range(n):
            # the bounds every product of update() keeps within (tvude.Feedback's too)
            v = vmax[j] * f
            if kb[j] < 0 or a[j] < 1 or vmax[j] < 1 or dt_max[j] < 1 \
                    or kb[j] * 65536 + a[j] >= SMALL or a[j] * dt_max[j] >= SMALL \
                    or dt_max[j] * f >= SMALL or 4 * v * dt_max[j] >= SMALL \
                    or v * (v // a[j] + 1) >= SMALL:
                raise ValueError("stuck-encoder constants beyond 32-bit ints")
        self.n = n
        self.fb_of = fb_of
        self.cmd_of = cmd_of
        self.f = f
        self.kb = kb
        self.a = a
        self.vmax = vmax
        self.dt_max = dt_max
        self.last = array("i", [0] * n)     # the position bits at the last change
        self.have = bytearray(n)
        self.dt = array("i", [0] * n)       # cycles since the last change
        self.dir = array("b", [0] * n)      # its direction, +1 / -1
        self.tau_ref = array("i", [0] * n)  # the torque bits in its cycle
        self.v = array("i", [0] * n)        # speed bound, quanta/cycle × f
        self.x = array("i", [0] * n)        # distance it must have gone since, quanta × f
        # the quantum: the smallest step seen; none yet: beyond any distance integrated
        self.quantum = array("i", [vmax[j] * dt_max[j] for j in range(n)])
        self.thr = array("i", [2 * q * f for q in self.quantum])   # two quanta × f
        self.joint = -1           # the joint found stuck (-1: none)

    def update(self, seen):
        """Once a cycle, after the frames: the first joint whose encoder is stuck, or -1."""
        dts = self.dt
        vs = self.v
        last = self.last
        fb_of = self.fb_of
        dt_max = self.dt_max
        bit = 1
        for j in range(self.n):
            dt = dts[j]
            if dt < dt_max[j]:
                dts[j] = dt + 1
            v = vs[j]
            if v > 0:
                self._coast(j, v)
            if seen & bit:
                b = fb_of[j]
                hi = b[3]
                if hi & 0x80:
                    hi -= 256
                raw = hi * 16777216 + (b[0] | (b[1] << 8) | (b[2] << 16))
                if raw != last[j]:
                    if self.have[j]:
                        self._moved(j, raw)
                    else:
                        self.have[j] = 1
                        last[j] = raw
                        dts[j] = 0
                elif self.x[j] >= self.thr[j]:
                    self.joint = j
                    vs[j] = 0     # reported once (the FAULT latches): a RESET starts afresh
                    self.x[j] = 0
                    return j
            bit <<= 1
        return -1

    def _coast(self, j, v):
        b = self.dir[j] * (self.tau_ref[j] - _torque(self.cmd_of[j]))   # braking, bits
        a = self.a[j]
        if b > 0:
            a += b * self.kb[j]
        if v > a:
            self.x[j] += v - a // 2
            self.v[j] = v - a
        else:
            self.v[j] = 0     # it may have stopped: the rest (v²/2a) is not counted

    def _moved(self, j, raw):
        step = raw - self.last[j]
        self.last[j] = raw
        self.dir[j] = 1 if step > 0 else -1
        if step < 0:
            step = -step
        dt = self.dt[j]
        if step < self.quantum[j]:
            self.quantum[j] = step
            self.thr[j] = 2 * step * self.f
        self.dt[j] = 0
        self.x[j] = 0
        self.tau_ref[j] = _torque(self.cmd_of[j])
        v = 0
        if dt < self.dt_max[j] and step <= self.vmax[j] * dt:   # else: a glitch
            # the position is known to a quantum either side: the joint went at least
            # step - quantum (a dither across one edge: nothing)
            f = self.f
            d = step - self.quantum[j]
            v = (d // dt) * f + ((d % dt) * f) // dt - self.a[j] * dt // 2
        self.v[j] = v if v > 0 else 0


class PyFeedback:
    """Feedback(fb_of, cmd_of, shift, kb, a, vmax, dt_max): update(seen) -> the oldest age,
    and `stuck`: the joint found stuck in that cycle (-1: none). See StuckEncoder."""

    def __init__(self, fb_of, cmd_of, shift, kb, a, vmax, dt_max):
        self.encoders = StuckEncoder(fb_of, cmd_of, shift, kb, a, vmax, dt_max)
        self.n = self.encoders.n
        self.ages = FeedbackAges(self.n)
        self.oldest = self.ages.oldest
        self.stuck = -1

    def update(self, seen):
        self.oldest = self.ages.update(seen)
        self.stuck = self.encoders.update(seen)
        return self.oldest

    def state(self, out):
        """The whole state into out (an array('i') of ROWS × n), row by row: age, last, have,
        dt, dir, tau_ref, v, x, quantum, thr."""
        n = self.n
        e = self.encoders
        rows = (self.ages.age, e.last, e.have, e.dt, e.dir, e.tau_ref, e.v, e.x, e.quantum,
                e.thr)
        for k in range(ROWS):
            row = rows[k]
            for j in range(n):
                out[k * n + j] = row[j]


Feedback = PyFeedback   # as the application's fw_feedback names the C module's
