// The fixed-point codec, fx_*: allocation-free fixed-point <-> real conversions for the
// firmware's CAN codec and host link (all_finite, the finiteness check, is modtvude.c's). On
// ports whose floats are heap objects (the Teensy's, the unix port's), `arr[i] = raw * scale`
// in Python allocates a float; these do the float work in C so the control loop can run with
// the heap locked. tvude_check_field and tvude_field are fx_route's too (tvude_route.c: it
// unpacks the feedback frames as fx_unpack does).
#include "modtvude.h"

// &arr[i] of fx_load and fx_store's (arr, i): arr a buffer of reals, IndexError outside it
static tvude_real *tvude_element(mp_obj_t arr_in, mp_obj_t i_in, mp_uint_t flags) {
    size_t len;
    tvude_real *a = tvude_any_buffer(arr_in, &len, flags);
    mp_int_t i = mp_obj_get_int(i_in);
    if (i < 0 || (size_t)i >= len) {
        mp_raise_type(&mp_type_IndexError);
    }
    return a + i;
}

// fx_load(arr, i, raw, scale): arr[i] = raw * scale (raw an int, scale a float)
static mp_obj_t tvude_fx_load(size_t n_args, const mp_obj_t *args) {
    (void)n_args;
    tvude_real *a = tvude_element(args[0], args[1], MP_BUFFER_WRITE);
    *a = (tvude_real)((mp_float_t)mp_obj_get_int(args[2]) * mp_obj_get_float(args[3]));
    return mp_const_none;
}
MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_fx_load_obj, 4, 4, tvude_fx_load);

// fx_store(arr, i, inv_scale, lo, hi) -> int: round(arr[i] * inv_scale) clamped to [lo, hi]
// (small ints); NaN gives 0.
static mp_obj_t tvude_fx_store(size_t n_args, const mp_obj_t *args) {
    (void)n_args;
    const tvude_real *a = tvude_element(args[0], args[1], MP_BUFFER_READ);
    double v = (double)*a * (double)mp_obj_get_float(args[2]);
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
MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_fx_store_obj, 5, 5, tvude_fx_store);

// Batch fixed point over the records of a buffer (the CAN codec: one call for every joint's
// frame of a kind, record i at buf[i * stride]). Fields are little endian, 1..4 bytes.

void tvude_check_field(size_t count, size_t stride, size_t offset, size_t nbytes,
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
int64_t tvude_field(const uint8_t *f, size_t nbytes, bool is_signed) {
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
MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_fx_unpack_obj, 8, 8, tvude_fx_unpack);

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
MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_fx_pack_obj, 8, 8, tvude_fx_pack);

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
MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_fx_bits_obj, 4, 4, tvude_fx_bits);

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
MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_fx_fill_obj, 4, 4, tvude_fx_fill);
