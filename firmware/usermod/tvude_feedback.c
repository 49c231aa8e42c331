// Each drive's feedback, supervised in C: Feedback, as fw_feedback's PyFeedback (its Python
// twin, FeedbackAges then StuckEncoder, kept for the interpreter without this module, defines
// it: the same integer arithmetic, reports and order). Their per-joint bytecode was some
// 22 000 M7 instructions a cycle; this is one call.
#include "modtvude.h"

#define TVUDE_AGE_CAP (1 << 20)
#define TVUDE_MAX_DRIVES 30 // a bit mask of them is a small int
#define TVUDE_SMALL (1 << 29) // every product the encoder test forms stays below this

// Feedback(fb_of, cmd_of, shift, kb, a, vmax, dt_max): fb_of, cmd_of: each joint's last
// feedback and command frame (tuples of buffers; the position is the int32 at byte 0 of the
// first, the torque bits the int16 at byte 0 of the second); the constants as tvude_params'
// ENC_* (array('i') of a value per joint; codegen/stuck_encoder.py). update(seen) -> the
// oldest feedback age (seen: the joints whose feedback came this cycle, a bit mask), and the
// joint found stuck in read-only `stuck` (-1: none); read-only n, oldest; state(out): 10 rows
// of n into array('i'): age, last, have, dt, dir, tau_ref, v, x, quantum, thr.
// The frames' buffers are read through pointers taken here, as a memoryview does: they must
// not be resized (the firmware's never are); the tuples are kept, and the buffers with them.
typedef struct _tvude_enc_t {
    const uint8_t *fb, *cmd;
    int32_t kb, a, vmax, dt_max; // the arm's constants
    int32_t age, last, have, dt, dir, tau_ref, v, x, quantum, thr; // the rows of state()
} tvude_enc_t;
#define TVUDE_FEEDBACK_ROWS 10

typedef struct _tvude_feedback_obj_t {
    mp_obj_base_t base;
    mp_obj_t fb_of, cmd_of;
    size_t n;
    int32_t f;
    mp_int_t oldest, stuck;
    tvude_enc_t enc[];
} tvude_feedback_obj_t;

static const tvude_int_attr_t tvude_feedback_int_attrs[] = {
    { MP_QSTR_stuck, offsetof(tvude_feedback_obj_t, stuck) },
    { MP_QSTR_oldest, offsetof(tvude_feedback_obj_t, oldest) },
    { MP_QSTR_n, offsetof(tvude_feedback_obj_t, n) },
};

// the frames of a tuple of n buffers of at least `least` bytes, into enc[j].fb (or .cmd)
static void tvude_feedback_frames(tvude_feedback_obj_t *self, mp_obj_t of, size_t least,
    bool cmd) {
    size_t count, len;
    mp_obj_t *items;
    mp_obj_get_array(of, &count, &items);
    if (count != self->n) {
        mp_raise_ValueError(MP_ERROR_TEXT("fb_of, cmd_of: a frame per joint"));
    }
    for (size_t j = 0; j < count; ++j) {
        const uint8_t *b = tvude_bytes(items[j], &len, MP_BUFFER_READ);
        if (len < least) {
            mp_raise_ValueError(MP_ERROR_TEXT("a frame too short for its field"));
        }
        if (cmd) {
            self->enc[j].cmd = b;
        } else {
            self->enc[j].fb = b;
        }
    }
}

static mp_obj_t tvude_feedback_make_new(const mp_obj_type_t *type, size_t n_args,
    size_t n_kw, const mp_obj_t *args) {
    mp_arg_check_num(n_args, n_kw, 7, 7, false);
    mp_int_t n_in = mp_obj_get_int(mp_obj_len(args[0]));
    if (n_in < 1 || n_in > TVUDE_MAX_DRIVES) {
        mp_raise_ValueError(MP_ERROR_TEXT("drives: 1 to 30"));
    }
    size_t n = (size_t)n_in;
    const int32_t *c[4];
    for (size_t k = 0; k < 4; ++k) {
        size_t len;
        c[k] = tvude_int32s(args[3 + k], &len);
        if (len != n) {
            mp_raise_ValueError(MP_ERROR_TEXT("kb, a, vmax, dt_max: a value per joint"));
        }
    }
    mp_int_t shift = mp_obj_get_int(args[2]);
    if (shift < 0 || shift > 20) {
        mp_raise_ValueError(MP_ERROR_TEXT("shift: 0 to 20"));
    }
    tvude_feedback_obj_t *self = mp_obj_malloc_var(tvude_feedback_obj_t, enc, tvude_enc_t, n,
        type);
    self->n = n;
    self->f = (int32_t)1 << shift;
    self->oldest = TVUDE_AGE_CAP;
    self->stuck = -1;
    self->fb_of = args[0];
    self->cmd_of = args[1];
    tvude_feedback_frames(self, args[0], 4, false);
    tvude_feedback_frames(self, args[1], 2, true);
    const int64_t f = self->f;
    for (size_t j = 0; j < n; ++j) {
        tvude_enc_t *e = &self->enc[j];
        const int64_t kb = c[0][j], a = c[1][j], vmax = c[2][j], dt_max = c[3][j];
        // the bounds every product of update() keeps within (fw_feedback checks the same)
        if (kb < 0 || a < 1 || vmax < 1 || dt_max < 1 || kb * 65536 + a >= TVUDE_SMALL
            || a * dt_max >= TVUDE_SMALL || dt_max * f >= TVUDE_SMALL
            || 4 * vmax * dt_max * f >= TVUDE_SMALL
            || vmax * f * (vmax * f / a + 1) >= TVUDE_SMALL) {
            mp_raise_ValueError(MP_ERROR_TEXT("stuck-encoder constants beyond 32-bit ints"));
        }
        e->kb = (int32_t)kb;
        e->a = (int32_t)a;
        e->vmax = (int32_t)vmax;
        e->dt_max = (int32_t)dt_max;
        e->age = TVUDE_AGE_CAP;
        e->last = e->have = e->dt = e->dir = e->tau_ref = e->v = e->x = 0;
        e->quantum = (int32_t)(vmax * dt_max);
        e->thr = 2 * e->quantum * self->f;
    }
    return MP_OBJ_FROM_PTR(self);
}

static int32_t tvude_enc_torque(const tvude_enc_t *e) {
    return (int16_t)((uint16_t)e->cmd[0] | (uint16_t)e->cmd[1] << 8);
}

// a cycle without a change of the bits: the distance it must at least have gone since, at the
// largest deceleration it can have had (the braking commanded, and the budget)
static void tvude_enc_coast(tvude_enc_t *e) {
    int32_t b = e->dir * (e->tau_ref - tvude_enc_torque(e)); // braking, bits
    int32_t a = e->a;
    if (b > 0) {
        a += b * e->kb;
    }
    if (e->v > a) {
        e->x += e->v - a / 2;
        e->v -= a;
    } else {
        e->v = 0; // it may have stopped: the rest (v²/2a) is not counted
    }
}

// the bits changed: the speed bound from the step, unless the step is a glitch
static void tvude_enc_moved(tvude_enc_t *e, int32_t raw, int32_t f) {
    int64_t step = (int64_t)raw - e->last;
    e->last = raw;
    e->dir = step > 0 ? 1 : -1;
    if (step < 0) {
        step = -step;
    }
    int32_t dt = e->dt;
    if (step < e->quantum) {
        e->quantum = (int32_t)step;
        e->thr = 2 * e->quantum * f;
    }
    e->dt = 0;
    e->x = 0;
    e->tau_ref = tvude_enc_torque(e);
    int32_t v = 0;
    if (dt < e->dt_max && step <= (int64_t)e->vmax * dt) {
        // the position is known to a quantum either side: at least step - quantum (d ≥ 0,
        // dt ≥ 1: C's division is Python's floor division here)
        int32_t d = (int32_t)step - e->quantum;
        v = (d / dt) * f + ((d % dt) * f) / dt - e->a * dt / 2;
    }
    e->v = v > 0 ? v : 0;
}

static mp_obj_t tvude_feedback_update(mp_obj_t self_in, mp_obj_t seen_in) {
    tvude_feedback_obj_t *self = MP_OBJ_TO_PTR(self_in);
    const mp_uint_t seen = (mp_uint_t)mp_obj_get_int(seen_in);
    const size_t n = self->n;
    tvude_enc_t *enc = self->enc;
    int32_t oldest = 0;
    for (size_t j = 0; j < n; ++j) { // the ages
        int32_t a = 0;
        if (!((seen >> j) & 1)) {
            a = enc[j].age;
            if (a < TVUDE_AGE_CAP) {
                a += 1;
            }
        }
        enc[j].age = a;
        if (a > oldest) {
            oldest = a;
        }
    }
    self->oldest = oldest;
    self->stuck = -1;
    for (size_t j = 0; j < n; ++j) { // the encoders
        tvude_enc_t *e = &enc[j];
        if (e->dt < e->dt_max) {
            e->dt += 1;
        }
        if (e->v > 0) {
            tvude_enc_coast(e);
        }
        if (!((seen >> j) & 1)) {
            continue;
        }
        const uint8_t *b = e->fb;
        int32_t raw = (int32_t)((uint32_t)b[0] | (uint32_t)b[1] << 8 | (uint32_t)b[2] << 16
            | (uint32_t)b[3] << 24);
        if (raw != e->last) {
            if (e->have) {
                tvude_enc_moved(e, raw, self->f);
            } else {
                e->have = 1;
                e->last = raw;
                e->dt = 0;
            }
        } else if (e->x >= e->thr) {
            self->stuck = (mp_int_t)j;
            e->v = 0; // reported once (the FAULT latches): a RESET starts afresh
            e->x = 0;
            break; // the joints after it wait for the next cycle, as in the twin
        }
    }
    return MP_OBJ_NEW_SMALL_INT(oldest);
}
static MP_DEFINE_CONST_FUN_OBJ_2(tvude_feedback_update_obj, tvude_feedback_update);

static mp_obj_t tvude_feedback_state(mp_obj_t self_in, mp_obj_t out_in) {
    tvude_feedback_obj_t *self = MP_OBJ_TO_PTR(self_in);
    size_t len, n = self->n;
    mp_buffer_info_t info;
    mp_get_buffer_raise(out_in, &info, MP_BUFFER_WRITE);
    len = info.len / sizeof(int32_t);
    if (info.typecode != 'i' || len < TVUDE_FEEDBACK_ROWS * n) {
        mp_raise_ValueError(MP_ERROR_TEXT("out: array('i') of 10 n"));
    }
    int32_t *out = (int32_t *)info.buf;
    for (size_t j = 0; j < n; ++j) {
        const tvude_enc_t *e = &self->enc[j];
        const int32_t row[TVUDE_FEEDBACK_ROWS] = { e->age, e->last, e->have, e->dt, e->dir,
                                                   e->tau_ref, e->v, e->x, e->quantum, e->thr };
        for (size_t k = 0; k < TVUDE_FEEDBACK_ROWS; ++k) {
            out[k * n + j] = row[k];
        }
    }
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_2(tvude_feedback_state_obj, tvude_feedback_state);

static const mp_rom_map_elem_t tvude_feedback_locals_dict_table[] = {
    { MP_ROM_QSTR(MP_QSTR_update), MP_ROM_PTR(&tvude_feedback_update_obj) },
    { MP_ROM_QSTR(MP_QSTR_state), MP_ROM_PTR(&tvude_feedback_state_obj) },
};
TVUDE_INT_ATTR_TYPE(Feedback, tvude_feedback);
