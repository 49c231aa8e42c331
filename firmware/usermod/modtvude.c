// MicroPython user C module `tvude`: the generated TvUDE control core as a Python type.
//
//   import tvude, array
//   ctl = tvude.Controller()                       # default parameters, TvUDE mode
//   q = array.array('d', [0.0] * tvude.N) ...       # 'f' for a single-precision core
//   status = ctl.step(q, qd, q_des, qd_des, qdd_des, tau)   # fills tau, allocates nothing
//   step = ctl.bind(q, qd, q_des, qd_des, qdd_des, tau)     # once; then status = step()
//
// The context (tvude_ctx) lives inside the object: allocated once when the object is made,
// never in the control loop. Buffers are read and written in place (buffer protocol), so a
// step allocates no heap memory and can run from a hard timer callback.
#include <string.h>

#include "py/mphal.h"
#include "py/obj.h"
#include "py/runtime.h"
#include "py/smallint.h"
#include "py/stream.h"

#include "tvude.h"

#if TVUDE_SINGLE_PRECISION
#define TVUDE_TYPECODE 'f'
#else
#define TVUDE_TYPECODE 'd'
#endif

typedef struct _tvude_controller_obj_t {
    mp_obj_base_t base;
    tvude_ctx ctx;
} tvude_controller_obj_t;

// A buffer of `count` tvude_real, for reading (or writing).
static tvude_real *tvude_buffer(mp_obj_t obj, size_t count, mp_uint_t flags) {
    mp_buffer_info_t info;
    mp_get_buffer_raise(obj, &info, flags);
    if (info.typecode != TVUDE_TYPECODE || info.len != count * sizeof(tvude_real)) {
        mp_raise_msg_varg(&mp_type_ValueError,
            MP_ERROR_TEXT("expected array('%c') of %d values"),
            TVUDE_TYPECODE, (int)count);
    }
    return (tvude_real *)info.buf;
}

static mp_obj_t tvude_controller_make_new(const mp_obj_type_t *type, size_t n_args,
    size_t n_kw, const mp_obj_t *args) {
    (void)args;
    mp_arg_check_num(n_args, n_kw, 0, 0, false);
    tvude_controller_obj_t *self = mp_obj_malloc(tvude_controller_obj_t, type);
    tvude_init(&self->ctx);
    return MP_OBJ_FROM_PTR(self);
}

// step(q, qd, q_des, qd_des, qdd_des, tau) -> status
static mp_obj_t tvude_controller_step(size_t n_args, const mp_obj_t *args) {
    (void)n_args; // always 7: checked by MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN
    tvude_controller_obj_t *self = MP_OBJ_TO_PTR(args[0]);
    const tvude_real *in[5];
    size_t i;
    for (i = 0; i < 5; ++i) {
        in[i] = tvude_buffer(args[1 + i], TVUDE_N, MP_BUFFER_READ);
    }
    tvude_real *tau = tvude_buffer(args[6], TVUDE_N, MP_BUFFER_WRITE);
    uint32_t status = tvude_step(&self->ctx, in[0], in[1], in[2], in[3], in[4], tau);
    return MP_OBJ_NEW_SMALL_INT(status);
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_controller_step_obj, 7, 7,
    tvude_controller_step);

// bind(q, qd, q_des, qd_des, qdd_des, tau) -> a Step: calling it, step() with no arguments,
// is step(q, qd, q_des, qd_des, qdd_des, tau) on these six buffers (each checked again at
// every call, as step checks them: a buffer's type and length, in C). From bytecode, six
// arguments cost the loop ~1 700 M7 instructions a cycle before the core runs; a call of a
// bound Step loads none. Made once at start-up (it allocates), called in the loop (it does not).
typedef struct _tvude_step_obj_t {
    mp_obj_base_t base;
    tvude_controller_obj_t *ctl;
    mp_obj_t buf[6];        // q, qd, q_des, qd_des, qdd_des, tau: kept alive by this object
} tvude_step_obj_t;

static mp_obj_t tvude_step_call(mp_obj_t self_in, size_t n_args, size_t n_kw,
    const mp_obj_t *args) {
    (void)args;
    mp_arg_check_num(n_args, n_kw, 0, 0, false);
    tvude_step_obj_t *self = MP_OBJ_TO_PTR(self_in);
    mp_obj_t call[7] = { MP_OBJ_FROM_PTR(self->ctl) };
    memcpy(call + 1, self->buf, sizeof self->buf);
    return tvude_controller_step(7, call);
}

static MP_DEFINE_CONST_OBJ_TYPE(
    tvude_type_Step,
    MP_QSTR_Step,
    MP_TYPE_FLAG_NONE,
    call, tvude_step_call
    );

static mp_obj_t tvude_controller_bind(size_t n_args, const mp_obj_t *args) {
    (void)n_args; // always 7: checked by MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN
    for (size_t i = 0; i < 6; ++i) {   // refused now rather than at the first step
        tvude_buffer(args[1 + i], TVUDE_N, i == 5 ? MP_BUFFER_WRITE : MP_BUFFER_READ);
    }
    tvude_step_obj_t *self = mp_obj_malloc(tvude_step_obj_t, &tvude_type_Step);
    self->ctl = MP_OBJ_TO_PTR(args[0]);
    memcpy(self->buf, args + 1, sizeof self->buf);
    return MP_OBJ_FROM_PTR(self);
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_controller_bind_obj, 7, 7,
    tvude_controller_bind);

// set_params(p) -> 0, or -(1 + index of the first bad value)
static mp_obj_t tvude_controller_set_params(mp_obj_t self_in, mp_obj_t p_in) {
    tvude_controller_obj_t *self = MP_OBJ_TO_PTR(self_in);
    tvude_params p;
    memcpy(&p, tvude_buffer(p_in, TVUDE_NP, MP_BUFFER_READ), sizeof p);
    return MP_OBJ_NEW_SMALL_INT(tvude_set_params(&self->ctx, &p));
}
static MP_DEFINE_CONST_FUN_OBJ_2(tvude_controller_set_params_obj, tvude_controller_set_params);

// get_params(p): fills p with the parameters in use
static mp_obj_t tvude_controller_get_params(mp_obj_t self_in, mp_obj_t p_in) {
    tvude_controller_obj_t *self = MP_OBJ_TO_PTR(self_in);
    memcpy(tvude_buffer(p_in, TVUDE_NP, MP_BUFFER_WRITE), &self->ctx.params,
        sizeof self->ctx.params);
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_2(tvude_controller_get_params_obj, tvude_controller_get_params);

static mp_obj_t tvude_controller_set_mode(mp_obj_t self_in, mp_obj_t mode_in) {
    tvude_controller_obj_t *self = MP_OBJ_TO_PTR(self_in);
    if (tvude_set_mode(&self->ctx, mp_obj_get_int(mode_in)) != 0) {
        mp_raise_ValueError(MP_ERROR_TEXT("unknown mode"));
    }
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_2(tvude_controller_set_mode_obj, tvude_controller_set_mode);

static mp_obj_t tvude_controller_reset(mp_obj_t self_in) {
    tvude_controller_obj_t *self = MP_OBJ_TO_PTR(self_in);
    tvude_reset(&self->ctx);
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_1(tvude_controller_reset_obj, tvude_controller_reset);

// diagnostics(buf): fills buf (NDIAG values: e, S, d_hat, kappa, sat)
static mp_obj_t tvude_controller_diagnostics(mp_obj_t self_in, mp_obj_t buf_in) {
    tvude_controller_obj_t *self = MP_OBJ_TO_PTR(self_in);
    memcpy(tvude_buffer(buf_in, TVUDE_NDIAG, MP_BUFFER_WRITE), tvude_diagnostics(&self->ctx),
        TVUDE_NDIAG * sizeof(tvude_real));
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_2(tvude_controller_diagnostics_obj, tvude_controller_diagnostics);

static const mp_rom_map_elem_t tvude_controller_locals_dict_table[] = {
    { MP_ROM_QSTR(MP_QSTR_step), MP_ROM_PTR(&tvude_controller_step_obj) },
    { MP_ROM_QSTR(MP_QSTR_bind), MP_ROM_PTR(&tvude_controller_bind_obj) },
    { MP_ROM_QSTR(MP_QSTR_set_params), MP_ROM_PTR(&tvude_controller_set_params_obj) },
    { MP_ROM_QSTR(MP_QSTR_get_params), MP_ROM_PTR(&tvude_controller_get_params_obj) },
    { MP_ROM_QSTR(MP_QSTR_set_mode), MP_ROM_PTR(&tvude_controller_set_mode_obj) },
    { MP_ROM_QSTR(MP_QSTR_reset), MP_ROM_PTR(&tvude_controller_reset_obj) },
    { MP_ROM_QSTR(MP_QSTR_diagnostics), MP_ROM_PTR(&tvude_controller_diagnostics_obj) },
};
static MP_DEFINE_CONST_DICT(tvude_controller_locals_dict, tvude_controller_locals_dict_table);

MP_DEFINE_CONST_OBJ_TYPE(
    tvude_type_Controller,
    MP_QSTR_Controller,
    MP_TYPE_FLAG_NONE,
    make_new, tvude_controller_make_new,
    locals_dict, &tvude_controller_locals_dict
    );

// Allocation-free fixed-point <-> real conversions and a finiteness check, for the firmware's
// CAN codec and host link. On ports whose floats are heap objects (the Teensy's, the unix
// port's), `arr[i] = raw * scale` in Python allocates a float; these do the float work in C
// so the control loop can run with the heap locked.

// A writable/readable buffer of tvude_real of any length; *len gets the count.
static tvude_real *tvude_any_buffer(mp_obj_t obj, size_t *len, mp_uint_t flags) {
    mp_buffer_info_t info;
    mp_get_buffer_raise(obj, &info, flags);
    if (info.typecode != TVUDE_TYPECODE) {
        mp_raise_msg_varg(&mp_type_ValueError, MP_ERROR_TEXT("expected array('%c')"),
            TVUDE_TYPECODE);
    }
    *len = info.len / sizeof(tvude_real);
    return (tvude_real *)info.buf;
}

static size_t tvude_index(mp_obj_t i_in, size_t len) {
    mp_int_t i = mp_obj_get_int(i_in);
    if (i < 0 || (size_t)i >= len) {
        mp_raise_type(&mp_type_IndexError);
    }
    return (size_t)i;
}

// fx_load(arr, i, raw, scale): arr[i] = raw * scale (raw an int, scale a float)
static mp_obj_t tvude_fx_load(size_t n_args, const mp_obj_t *args) {
    (void)n_args;
    size_t len;
    tvude_real *a = tvude_any_buffer(args[0], &len, MP_BUFFER_WRITE);
    a[tvude_index(args[1], len)] =
        (tvude_real)((mp_float_t)mp_obj_get_int(args[2]) * mp_obj_get_float(args[3]));
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_fx_load_obj, 4, 4, tvude_fx_load);

// fx_store(arr, i, inv_scale, lo, hi) -> int: round(arr[i] * inv_scale) clamped to [lo, hi]
// (small ints); NaN gives 0.
static mp_obj_t tvude_fx_store(size_t n_args, const mp_obj_t *args) {
    (void)n_args;
    size_t len;
    const tvude_real *a = tvude_any_buffer(args[0], &len, MP_BUFFER_READ);
    double v = (double)a[tvude_index(args[1], len)] * (double)mp_obj_get_float(args[2]);
    mp_int_t lo = mp_obj_get_int(args[3]), hi = mp_obj_get_int(args[4]), r;
    if (!(v == v)) {
        r = 0;
    } else if (v <= (double)lo) {
        r = lo;
    } else if (v >= (double)hi) {
        r = hi;
    } else {
        r = (mp_int_t)(v < 0.0 ? v - 0.5 : v + 0.5); // round half away from zero
    }
    return MP_OBJ_NEW_SMALL_INT(r);
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_fx_store_obj, 5, 5, tvude_fx_store);

// Batch fixed point over the records of a buffer (the CAN codec: one call for every joint's
// frame of a kind, record i at buf[i * stride]). Fields are little endian, 1..4 bytes.

// The writable/readable bytes of a buffer; *len gets their count.
static uint8_t *tvude_bytes(mp_obj_t obj, size_t *len, mp_uint_t flags) {
    mp_buffer_info_t info;
    mp_get_buffer_raise(obj, &info, flags);
    *len = info.len;
    return (uint8_t *)info.buf;
}

static void tvude_check_field(size_t count, size_t stride, size_t offset, size_t nbytes,
    size_t len) {
    if (nbytes < 1 || nbytes > 4 || offset + nbytes > stride || count * stride > len) {
        mp_raise_ValueError(MP_ERROR_TEXT("field outside the records"));
    }
}

// round(v) half to even, as Python's round() and cantools (v finite, |v| < 2**31)
static mp_int_t tvude_round_even(double v) {
    mp_int_t t = (mp_int_t)v; // toward zero
    double frac = v - (double)t; // exact here
    if (frac > 0.5 || (frac == 0.5 && (t & 1))) {
        return t + 1;
    }
    if (frac < -0.5 || (frac == -0.5 && (t & 1))) {
        return t - 1;
    }
    return t;
}

// a little-endian field of 1..4 bytes
static int64_t tvude_field(const uint8_t *f, size_t nbytes, bool is_signed) {
    uint32_t raw = 0;
    for (size_t b = 0; b < nbytes; ++b) {
        raw |= (uint32_t)f[b] << (8 * b);
    }
    int64_t v = raw;
    if (is_signed && (raw >> (8 * nbytes - 1)) & 1) {
        v -= (int64_t)1 << (8 * nbytes);
    }
    return v;
}

// fx_unpack(out, buf, stride, offset, nbytes, signed, scale, mask): for every i < len(out)
// with bit i of mask set, out[i] = (the field of record i) * scale
static mp_obj_t tvude_fx_unpack(size_t n_args, const mp_obj_t *args) {
    (void)n_args;
    size_t count, len;
    tvude_real *out = tvude_any_buffer(args[0], &count, MP_BUFFER_WRITE);
    const uint8_t *buf = tvude_bytes(args[1], &len, MP_BUFFER_READ);
    size_t stride = mp_obj_get_int(args[2]), offset = mp_obj_get_int(args[3]);
    size_t nbytes = mp_obj_get_int(args[4]);
    bool is_signed = mp_obj_is_true(args[5]);
    double scale = mp_obj_get_float(args[6]);
    mp_uint_t mask = mp_obj_get_int(args[7]);
    tvude_check_field(count, stride, offset, nbytes, len);
    for (size_t i = 0; i < count && i < 30; ++i) {
        if (!(mask & ((mp_uint_t)1 << i))) {
            continue;
        }
        out[i] = (tvude_real)((double)tvude_field(buf + i * stride + offset, nbytes, is_signed)
            * scale);
    }
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_fx_unpack_obj, 8, 8, tvude_fx_unpack);

// fx_pack(buf, stride, offset, nbytes, arr, scale, lo, hi): the field of record i, for every
// i < len(arr), = round(arr[i] / scale) half to even, clamped to [lo, hi]; NaN packs as 0
// (byte for byte as cantools encodes, and the codec's Python path)
static mp_obj_t tvude_fx_pack(size_t n_args, const mp_obj_t *args) {
    (void)n_args;
    size_t count, len;
    uint8_t *buf = tvude_bytes(args[0], &len, MP_BUFFER_WRITE);
    size_t stride = mp_obj_get_int(args[1]), offset = mp_obj_get_int(args[2]);
    size_t nbytes = mp_obj_get_int(args[3]);
    const tvude_real *a = tvude_any_buffer(args[4], &count, MP_BUFFER_READ);
    double scale = mp_obj_get_float(args[5]);
    mp_int_t lo = mp_obj_get_int(args[6]), hi = mp_obj_get_int(args[7]);
    tvude_check_field(count, stride, offset, nbytes, len);
    for (size_t i = 0; i < count; ++i) {
        double v = (double)a[i] / scale;
        mp_int_t r;
        if (v > (double)hi) {
            r = hi;
        } else if (v < (double)lo) {
            r = lo;
        } else if (v == v) {
            r = tvude_round_even(v);
        } else {
            r = 0;
        }
        uint8_t *f = buf + i * stride + offset;
        for (size_t b = 0; b < nbytes; ++b) {
            f[b] = (uint8_t)(((mp_uint_t)r >> (8 * b)) & 0xFF);
        }
    }
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_fx_pack_obj, 8, 8, tvude_fx_pack);

// fx_bits(buf, stride, offset, mask) -> int: over the records i in mask (i < len(buf) /
// stride), (the records whose byte at offset is nonzero) << 8 | OR of those bytes
static mp_obj_t tvude_fx_bits(size_t n_args, const mp_obj_t *args) {
    (void)n_args;
    size_t len;
    const uint8_t *buf = tvude_bytes(args[0], &len, MP_BUFFER_READ);
    size_t stride = mp_obj_get_int(args[1]), offset = mp_obj_get_int(args[2]);
    mp_uint_t mask = mp_obj_get_int(args[3]), joints = 0, bits = 0;
    if (stride < 1 || offset >= stride) {
        mp_raise_ValueError(MP_ERROR_TEXT("field outside the records"));
    }
    for (size_t i = 0; i < len / stride && i < 22; ++i) {
        uint8_t b = buf[i * stride + offset];
        if ((mask & ((mp_uint_t)1 << i)) && b) {
            joints |= (mp_uint_t)1 << i;
            bits |= b;
        }
    }
    return MP_OBJ_NEW_SMALL_INT((mp_int_t)(joints << 8 | bits));
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_fx_bits_obj, 4, 4, tvude_fx_bits);

// fx_fill(buf, stride, offset, value): the byte at offset of every record = value & 0xFF
static mp_obj_t tvude_fx_fill(size_t n_args, const mp_obj_t *args) {
    (void)n_args;
    size_t len;
    uint8_t *buf = tvude_bytes(args[0], &len, MP_BUFFER_WRITE);
    size_t stride = mp_obj_get_int(args[1]), offset = mp_obj_get_int(args[2]);
    uint8_t value = (uint8_t)(mp_obj_get_int(args[3]) & 0xFF);
    if (stride < 1 || offset >= stride) {
        mp_raise_ValueError(MP_ERROR_TEXT("field outside the records"));
    }
    for (size_t i = 0; i < len / stride; ++i) {
        buf[i * stride + offset] = value;
    }
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_fx_fill_obj, 4, 4, tvude_fx_fill);

// The CAN frames of a cycle in one call each way (the per-frame bytecode of dispatching,
// copying and sending was half the firmware's cycle). Received frames are records of one
// buffer, `rec` bytes each: the id (uint32, little endian; 0xFFFFFFFF for a frame that is not
// this arm's: extended, RTR, another bus), the data length (byte 4), the data from byte 8
// (fw_drives.put_record writes them).

// The int32 values of an array('i') (or 'I'); *len gets their count.
static const int32_t *tvude_int32s(mp_obj_t obj, size_t *len) {
    mp_buffer_info_t info;
    mp_get_buffer_raise(obj, &info, MP_BUFFER_READ);
    if (info.typecode != 'i' && info.typecode != 'I') {
        mp_raise_ValueError(MP_ERROR_TEXT("expected array('i')"));
    }
    *len = info.len / sizeof(int32_t);
    return (const int32_t *)info.buf;
}

enum { ROUTE_FB, ROUTE_STATUS, ROUTE_STOP, ROUTE_UNKNOWN, ROUTE_MALFORMED, ROUTE_FAULTS,
    ROUTE_FAULT_JOINTS, ROUTE_N };
#define TVUDE_FB_FIELDS 4

// fx_route(frames, start, count, ctx) -> -1 or index: records start..count-1 of `frames`
// sorted by id. ctx = (rec, ids, fb_all, status_all, out, fb_fields, fb_outs, fb_faults_at),
// made once: ids = array('i') of the n feedback ids, the n status ids and the stop id. A
// feedback frame of the right length is copied into record j of fb_all and unpacked at once:
// field f (fb_fields[f] = (offset, bytes, signed, scale), as fx_unpack) into fb_outs[f][j];
// its joint is or-ed into out[0] (the joints whose feedback came, kept across calls). A status
// frame is copied into record j of status_all. out[1:7] get, for this call's frames: the
// joints whose status came (bit mask), whether a STOP came, how many frames were not this
// arm's and how many had the wrong length, the OR of the feedback frames' fault bytes (at
// fb_faults_at) and the joints whose byte was set. Returns -1 when every frame was routed and
// out[1:7] are all zero; else the index of the first record not routed (count, or a second
// status frame of a joint, which waits until the caller has read the first).
static mp_obj_t tvude_fx_route(size_t n_args, const mp_obj_t *args) {
    (void)n_args;
    size_t len, nids, fb_len, st_len, nout, nfields, nouts, nctx;
    mp_obj_t *ctx;
    const uint8_t *frames = tvude_bytes(args[0], &len, MP_BUFFER_READ);
    size_t i = mp_obj_get_int(args[1]), count = mp_obj_get_int(args[2]);
    mp_obj_get_array(args[3], &nctx, &ctx);
    if (nctx != 8) {
        mp_raise_ValueError(MP_ERROR_TEXT("ctx: (rec, ids, fb_all, status_all, out, fb_fields, "
            "fb_outs, fb_faults_at)"));
    }
    size_t rec = mp_obj_get_int(ctx[0]);
    const int32_t *ids = tvude_int32s(ctx[1], &nids);
    uint8_t *fb_all = tvude_bytes(ctx[2], &fb_len, MP_BUFFER_WRITE);
    uint8_t *st_all = tvude_bytes(ctx[3], &st_len, MP_BUFFER_WRITE);
    mp_buffer_info_t info;
    mp_get_buffer_raise(ctx[4], &info, MP_BUFFER_WRITE);
    int32_t *out = (int32_t *)info.buf;
    mp_obj_t *fields, *outs;
    mp_obj_get_array(ctx[5], &nfields, &fields);
    mp_obj_get_array(ctx[6], &nouts, &outs);
    size_t faults_at = mp_obj_get_int(ctx[7]);
    size_t n = nids / 2;
    nout = info.len / sizeof(int32_t);
    if (nids != 2 * n + 1 || n < 1 || n > 22 || (info.typecode != 'i' && info.typecode != 'I')
        || nout < ROUTE_N || nfields != nouts || nfields > TVUDE_FB_FIELDS) {
        mp_raise_ValueError(MP_ERROR_TEXT("ids: 2n + 1 values, out: array('i', 7), "
            "a field spec per output"));
    }
    fb_len /= n;
    st_len /= n;
    if (rec < 8 || fb_len + 8 > rec || st_len + 8 > rec || count * rec > len
        || faults_at >= fb_len) {
        mp_raise_ValueError(MP_ERROR_TEXT("records outside the buffer"));
    }
    tvude_real *dst[TVUDE_FB_FIELDS];
    size_t at[TVUDE_FB_FIELDS], nbytes[TVUDE_FB_FIELDS];
    bool sign[TVUDE_FB_FIELDS];
    double scale[TVUDE_FB_FIELDS];
    for (size_t f = 0; f < nfields; ++f) {
        size_t nspec, count_f;
        mp_obj_t *spec;
        mp_obj_get_array(fields[f], &nspec, &spec);
        if (nspec != 4) {
            mp_raise_ValueError(MP_ERROR_TEXT("a field: (offset, bytes, signed, scale)"));
        }
        at[f] = mp_obj_get_int(spec[0]);
        nbytes[f] = mp_obj_get_int(spec[1]);
        sign[f] = mp_obj_is_true(spec[2]);
        scale[f] = mp_obj_get_float(spec[3]);
        dst[f] = tvude_any_buffer(outs[f], &count_f, MP_BUFFER_WRITE);
        tvude_check_field(n, fb_len, at[f], nbytes[f], n * fb_len);
        if (count_f < n) {
            mp_raise_ValueError(MP_ERROR_TEXT("an output shorter than the joints"));
        }
    }
    memset(out + ROUTE_STATUS, 0, (ROUTE_N - ROUTE_STATUS) * sizeof(int32_t));
    for (; i < count; ++i) {
        const uint8_t *r = frames + i * rec;
        const int32_t id = (int32_t)((uint32_t)r[0] | (uint32_t)r[1] << 8 | (uint32_t)r[2] << 16
            | (uint32_t)r[3] << 24);
        const size_t dlc = r[4];
        size_t k;
        for (k = 0; k < nids && ids[k] != id; ++k) {
        }
        if (id < 0 || k == nids) {
            out[ROUTE_UNKNOWN] += 1;
        } else if (k == 2 * n) {
            out[ROUTE_STOP] = 1;
        } else if (k < n) {
            if (dlc != fb_len) {
                out[ROUTE_MALFORMED] += 1;
                continue;
            }
            const uint8_t *data = r + 8;
            memcpy(fb_all + k * fb_len, data, fb_len);
            for (size_t f = 0; f < nfields; ++f) {
                dst[f][k] = (tvude_real)((double)tvude_field(data + at[f], nbytes[f], sign[f])
                    * scale[f]);
            }
            if (data[faults_at]) {
                out[ROUTE_FAULTS] |= data[faults_at];
                out[ROUTE_FAULT_JOINTS] |= 1 << k;
            }
            out[ROUTE_FB] |= 1 << k;
        } else if (dlc != st_len) {
            out[ROUTE_MALFORMED] += 1;
        } else {
            k -= n;
            if (out[ROUTE_STATUS] & (1 << k)) {
                break;
            }
            memcpy(st_all + k * st_len, r + 8, st_len);
            out[ROUTE_STATUS] |= 1 << k;
        }
    }
    for (size_t k = ROUTE_STATUS; k < ROUTE_N; ++k) {
        if (out[k]) {
            return MP_OBJ_NEW_SMALL_INT(i);
        }
    }
    return MP_OBJ_NEW_SMALL_INT(i < count ? (mp_int_t)i : -1);
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_fx_route_obj, 4, 4, tvude_fx_route);

// can_recv_all(recvs, rx, frames, count, rec, skip) -> count: every frame waiting on the
// controllers as records of `frames` from record `count` on, until it is full; recvs: a
// tuple of machine.CAN.recv bound methods, rx the list they fill ([id, memoryview, flags,
// errors]), skip the flags of frames that are not the arm's (extended id, RTR).
static mp_obj_t tvude_can_recv_all(size_t n_args, const mp_obj_t *args) {
    (void)n_args;
    size_t nrecv, len, rx_len;
    mp_obj_t *recvs, *rx;
    mp_obj_get_array(args[0], &nrecv, &recvs);
    uint8_t *frames = tvude_bytes(args[2], &len, MP_BUFFER_WRITE);
    size_t count = mp_obj_get_int(args[3]), rec = mp_obj_get_int(args[4]);
    mp_int_t skip = mp_obj_get_int(args[5]);
    if (rec < 8) {
        mp_raise_ValueError(MP_ERROR_TEXT("records outside the buffer"));
    }
    for (size_t b = 0; b < nrecv; ++b) {
        while ((count + 1) * rec <= len) {
            if (mp_call_function_1(recvs[b], args[1]) == mp_const_none) {
                break;
            }
            mp_obj_get_array(args[1], &rx_len, &rx);
            if (rx_len < 3) {
                mp_raise_ValueError(MP_ERROR_TEXT("rx: [id, data, flags, errors]"));
            }
            size_t dlc;
            const uint8_t *data = tvude_bytes(rx[1], &dlc, MP_BUFFER_READ);
            uint32_t id = (mp_obj_get_int(rx[2]) & skip) ? 0xFFFFFFFFu
                : (uint32_t)mp_obj_get_int(rx[0]);
            uint8_t *r = frames + count * rec;
            r[0] = id & 0xFF;
            r[1] = (id >> 8) & 0xFF;
            r[2] = (id >> 16) & 0xFF;
            r[3] = id >> 24;
            r[4] = (uint8_t)(dlc > 255 ? 255 : dlc);
            memcpy(r + 8, data, dlc < rec - 8 ? dlc : rec - 8);
            count++;
        }
    }
    return MP_OBJ_NEW_SMALL_INT(count);
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_can_recv_all_obj, 6, 6, tvude_can_recv_all);

// send_all(sends, bus_of, ids, datas) -> failed: sends[bus_of[j]](ids[j], datas[j]) for every
// joint j (sends: a tuple of machine.CAN.send bound methods, one a bus; bus_of, ids: tuples
// of small ints; datas: a tuple of preallocated memoryviews); how many returned None (a full
// transmit queue).
static mp_obj_t tvude_send_all(size_t n_args, const mp_obj_t *args) {
    (void)n_args;
    size_t nsend, nbus, nid, ndata, failed = 0;
    mp_obj_t *sends, *bus_of, *ids, *datas;
    mp_obj_get_array(args[0], &nsend, &sends);
    mp_obj_get_array(args[1], &nbus, &bus_of);
    mp_obj_get_array(args[2], &nid, &ids);
    mp_obj_get_array(args[3], &ndata, &datas);
    if (nbus != nid || ndata != nid) {
        mp_raise_ValueError(MP_ERROR_TEXT("bus_of, ids, datas: one per frame"));
    }
    for (size_t j = 0; j < nid; ++j) {
        size_t b = mp_obj_get_int(bus_of[j]);
        if (b >= nsend) {
            mp_raise_type(&mp_type_IndexError);
        }
        if (mp_call_function_2(sends[b], ids[j], datas[j]) == mp_const_none) {
            failed++;
        }
    }
    return MP_OBJ_NEW_SMALL_INT(failed);
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_send_all_obj, 4, 4, tvude_send_all);

// Stats(period_us, window): the loop's timing statistics in C, as fw_stats.Stats (its Python
// twin, kept for the interpreter without this module, defines them): two calls a cycle with
// no bytecode inside. Read-only attributes: nominal, mean, jitter, max_exec, overruns.
typedef struct _tvude_stats_obj_t {
    mp_obj_base_t base;
    mp_int_t nominal, window, last, sum, count, mean, jitter, max_exec, overruns;
    mp_uint_t begun;   // mp_hal_ticks_us() at the last tick: done()'s start
    bool started;
} tvude_stats_obj_t;

// time.ticks_diff(a, b) of two ticks_us values
static mp_int_t tvude_ticks_diff(mp_uint_t a, mp_uint_t b) {
    return ((a - b + MICROPY_PY_TIME_TICKS_PERIOD / 2) & (MICROPY_PY_TIME_TICKS_PERIOD - 1))
           - MICROPY_PY_TIME_TICKS_PERIOD / 2;
}

// a // b as Python's (floor), b > 0
static mp_int_t tvude_floor_div(mp_int_t a, mp_int_t b) {
    mp_int_t q = a / b;
    return (a % b != 0 && a < 0) ? q - 1 : q;
}

static mp_obj_t tvude_stats_make_new(const mp_obj_type_t *type, size_t n_args, size_t n_kw,
    const mp_obj_t *args) {
    mp_arg_check_num(n_args, n_kw, 2, 2, false);
    tvude_stats_obj_t *self = mp_obj_malloc(tvude_stats_obj_t, type);
    self->nominal = mp_obj_get_int(args[0]);
    self->window = mp_obj_get_int(args[1]);
    if (self->window < 1) {
        mp_raise_ValueError(MP_ERROR_TEXT("window < 1"));
    }
    self->last = self->sum = self->count = self->mean = 0;
    self->begun = 0;
    self->jitter = self->max_exec = self->overruns = 0;
    self->started = false;
    return MP_OBJ_FROM_PTR(self);
}

// tick(t_us, missed): at the start of a cycle, its tick time (the layer's tick_us) and the
// ticks missed; the cycle's own time starts here (the clock read in C: done())
static mp_obj_t tvude_stats_tick(mp_obj_t self_in, mp_obj_t t_in, mp_obj_t missed_in) {
    tvude_stats_obj_t *self = MP_OBJ_TO_PTR(self_in);
    self->begun = mp_hal_ticks_us();
    mp_int_t t = mp_obj_get_int(t_in), missed = mp_obj_get_int(missed_in);
    if (self->started) {
        // time.ticks_diff(t, last)
        mp_int_t dt = tvude_ticks_diff((mp_uint_t)t, (mp_uint_t)self->last);
        mp_int_t dev = dt - self->nominal * (1 + missed);
        self->sum += dt;
        self->count += 1;
        if (dev < 0) {
            dev = -dev;
        }
        if (dev > self->jitter) {
            self->jitter = dev;
        }
        if (self->count >= self->window) {
            self->mean = tvude_floor_div(self->sum, self->count);
            self->sum = 0;
            self->count = 0;
        } else if (self->mean == 0) {
            self->mean = tvude_floor_div(self->sum, self->count);
        }
    }
    self->started = true;
    self->last = t;
    self->overruns += missed;
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_3(tvude_stats_tick_obj, tvude_stats_tick);

// done(): at the end of a cycle, how long it took since tick() (ticks_us, read here: from
// bytecode two clock reads and a ticks_diff cost ~900 M7 instructions a cycle); done(exec_us):
// that time given
static mp_obj_t tvude_stats_done(size_t n_args, const mp_obj_t *args) {
    tvude_stats_obj_t *self = MP_OBJ_TO_PTR(args[0]);
    mp_int_t e = n_args > 1 ? mp_obj_get_int(args[1])
        : tvude_ticks_diff(mp_hal_ticks_us(), self->begun);
    if (e > self->max_exec) {
        self->max_exec = e;
    }
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_stats_done_obj, 1, 2, tvude_stats_done);

static void tvude_stats_attr(mp_obj_t self_in, qstr attr, mp_obj_t *dest) {
    tvude_stats_obj_t *self = MP_OBJ_TO_PTR(self_in);
    if (dest[0] != MP_OBJ_NULL) {
        return; // read-only
    }
    switch (attr) {
        case MP_QSTR_nominal:
            dest[0] = MP_OBJ_NEW_SMALL_INT(self->nominal);
            break;
        case MP_QSTR_mean:
            dest[0] = MP_OBJ_NEW_SMALL_INT(self->mean);
            break;
        case MP_QSTR_jitter:
            dest[0] = MP_OBJ_NEW_SMALL_INT(self->jitter);
            break;
        case MP_QSTR_max_exec:
            dest[0] = MP_OBJ_NEW_SMALL_INT(self->max_exec);
            break;
        case MP_QSTR_overruns:
            dest[0] = MP_OBJ_NEW_SMALL_INT(self->overruns);
            break;
        default:
            dest[1] = MP_OBJ_SENTINEL; // the methods, from the locals dict
    }
}

static const mp_rom_map_elem_t tvude_stats_locals_dict_table[] = {
    { MP_ROM_QSTR(MP_QSTR_tick), MP_ROM_PTR(&tvude_stats_tick_obj) },
    { MP_ROM_QSTR(MP_QSTR_done), MP_ROM_PTR(&tvude_stats_done_obj) },
};
static MP_DEFINE_CONST_DICT(tvude_stats_locals_dict, tvude_stats_locals_dict_table);

MP_DEFINE_CONST_OBJ_TYPE(
    tvude_type_Stats,
    MP_QSTR_Stats,
    MP_TYPE_FLAG_NONE,
    make_new, tvude_stats_make_new,
    attr, tvude_stats_attr,
    locals_dict, &tvude_stats_locals_dict
    );

// Each drive's feedback, supervised in C: Feedback, as fw_feedback's PyFeedback (its Python
// twin, FeedbackAges then StuckEncoder, kept for the interpreter without this module, defines
// it: the same integer arithmetic, reports and order). Their per-joint bytecode was some
// 22 000 M7 instructions a cycle; this is one call.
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

static void tvude_feedback_attr(mp_obj_t self_in, qstr attr, mp_obj_t *dest) {
    tvude_feedback_obj_t *self = MP_OBJ_TO_PTR(self_in);
    if (dest[0] != MP_OBJ_NULL) {
        return; // read-only
    }
    if (attr == MP_QSTR_stuck) {
        dest[0] = MP_OBJ_NEW_SMALL_INT(self->stuck);
    } else if (attr == MP_QSTR_oldest) {
        dest[0] = MP_OBJ_NEW_SMALL_INT(self->oldest);
    } else if (attr == MP_QSTR_n) {
        dest[0] = MP_OBJ_NEW_SMALL_INT(self->n);
    } else {
        dest[1] = MP_OBJ_SENTINEL; // the methods, from the locals dict
    }
}

static const mp_rom_map_elem_t tvude_feedback_locals_dict_table[] = {
    { MP_ROM_QSTR(MP_QSTR_update), MP_ROM_PTR(&tvude_feedback_update_obj) },
    { MP_ROM_QSTR(MP_QSTR_state), MP_ROM_PTR(&tvude_feedback_state_obj) },
};
static MP_DEFINE_CONST_DICT(tvude_feedback_locals_dict, tvude_feedback_locals_dict_table);

MP_DEFINE_CONST_OBJ_TYPE(
    tvude_type_Feedback,
    MP_QSTR_Feedback,
    MP_TYPE_FLAG_NONE,
    make_new, tvude_feedback_make_new,
    attr, tvude_feedback_attr,
    locals_dict, &tvude_feedback_locals_dict
    );

// all_finite(arr) -> bool: no NaN or Inf in arr
static mp_obj_t tvude_all_finite(mp_obj_t arr_in) {
    size_t len, i;
    const tvude_real *a = tvude_any_buffer(arr_in, &len, MP_BUFFER_READ);
    for (i = 0; i < len; ++i) {
        if (!(a[i] - a[i] == 0)) {
            return mp_const_false;
        }
    }
    return mp_const_true;
}
static MP_DEFINE_CONST_FUN_OBJ_1(tvude_all_finite_obj, tvude_all_finite);

// recv_once(sock, buf) -> int or None: one datagram into buf (a socket's readinto() reads on
// until buf is full, which joins datagrams); None if nothing is waiting on a non-blocking
// socket.
static mp_obj_t tvude_recv_once(mp_obj_t sock_in, mp_obj_t buf_in) {
    mp_buffer_info_t info;
    mp_get_buffer_raise(buf_in, &info, MP_BUFFER_WRITE);
    int err;
    mp_uint_t got = mp_stream_rw(sock_in, info.buf, info.len, &err,
        MP_STREAM_RW_READ | MP_STREAM_RW_ONCE);
    if (err != 0) {
        if (mp_is_nonblocking_error(err)) {
            return mp_const_none;
        }
        mp_raise_OSError(err);
    }
    return MP_OBJ_NEW_SMALL_INT(got);
}
static MP_DEFINE_CONST_FUN_OBJ_2(tvude_recv_once_obj, tvude_recv_once);

static const mp_rom_map_elem_t tvude_module_globals_table[] = {
    { MP_ROM_QSTR(MP_QSTR___name__), MP_ROM_QSTR(MP_QSTR_tvude) },
    { MP_ROM_QSTR(MP_QSTR_Controller), MP_ROM_PTR(&tvude_type_Controller) },
    { MP_ROM_QSTR(MP_QSTR_Stats), MP_ROM_PTR(&tvude_type_Stats) },
    { MP_ROM_QSTR(MP_QSTR_Feedback), MP_ROM_PTR(&tvude_type_Feedback) },
    { MP_ROM_QSTR(MP_QSTR_fx_load), MP_ROM_PTR(&tvude_fx_load_obj) },
    { MP_ROM_QSTR(MP_QSTR_fx_store), MP_ROM_PTR(&tvude_fx_store_obj) },
    { MP_ROM_QSTR(MP_QSTR_fx_unpack), MP_ROM_PTR(&tvude_fx_unpack_obj) },
    { MP_ROM_QSTR(MP_QSTR_fx_pack), MP_ROM_PTR(&tvude_fx_pack_obj) },
    { MP_ROM_QSTR(MP_QSTR_fx_bits), MP_ROM_PTR(&tvude_fx_bits_obj) },
    { MP_ROM_QSTR(MP_QSTR_fx_fill), MP_ROM_PTR(&tvude_fx_fill_obj) },
    { MP_ROM_QSTR(MP_QSTR_fx_route), MP_ROM_PTR(&tvude_fx_route_obj) },
    { MP_ROM_QSTR(MP_QSTR_can_recv_all), MP_ROM_PTR(&tvude_can_recv_all_obj) },
    { MP_ROM_QSTR(MP_QSTR_send_all), MP_ROM_PTR(&tvude_send_all_obj) },
    { MP_ROM_QSTR(MP_QSTR_all_finite), MP_ROM_PTR(&tvude_all_finite_obj) },
    { MP_ROM_QSTR(MP_QSTR_recv_once), MP_ROM_PTR(&tvude_recv_once_obj) },
    { MP_ROM_QSTR(MP_QSTR_N), MP_ROM_INT(TVUDE_N) },
    { MP_ROM_QSTR(MP_QSTR_NP), MP_ROM_INT(TVUDE_NP) },
    { MP_ROM_QSTR(MP_QSTR_NDIAG), MP_ROM_INT(TVUDE_NDIAG) },
    // @TVUDE_NAMES@ the modes and status bits, filled in from codegen/names.py
};
static MP_DEFINE_CONST_DICT(tvude_module_globals, tvude_module_globals_table);

const mp_obj_module_t tvude_user_cmodule = {
    .base = { &mp_type_module },
    .globals = (mp_obj_dict_t *)&tvude_module_globals,
};

MP_REGISTER_MODULE(MP_QSTR_tvude, tvude_user_cmodule);
