// MicroPython user C module `tvmav`: the MAVLink 2 framing of the firmware's link, in C where
// the interpreter would be slow or would allocate: the X.25 CRC, SHA-256 signing and checking,
// the replay table, and the conversions between the wire's numbers and array('d') buffers.
// The message layouts (ids, CRC extras, field offsets) are generated from the dialect XML
// (tvude_mav.py, codegen/mavlink.py); nothing here knows a message.
//
//   st = bytearray(tvmav.STATE_LEN); tvmav.set_key(st, key32, link_id, timestamp_bytes6)
//   n = tvmav.finish(buf, plen, msgid, crc_extra, seq, sysid, compid, st)   # frame in buf[0:n]
//   r = tvmav.accept(st, buf, off, avail, crc_extra)   # OK_SIGNED, OK_UNSIGNED, BAD_CRC, ...
//
// Nothing here allocates: every function works on buffers given to it.
#include <string.h>
#include <math.h>

#include "py/obj.h"
#include "py/runtime.h"
#include "py/stream.h"

#define HEADER_LEN 10
#define SIG_LEN 13
#define IFLAG_SIGNED 0x01
#define STREAMS 8
// the signing state: key[32], link_id, has_key, timestamp u48 LE, then STREAMS entries of
// (used, sysid, compid, link_id, timestamp u48 LE)
#define ST_KEY 0
#define ST_LINK 32
#define ST_HAS_KEY 33
#define ST_TS 34
#define ST_STREAMS 40
#define STREAM_LEN 10
#define STATE_LEN (ST_STREAMS + STREAMS * STREAM_LEN)
// a signed frame's timestamp at or above this is refused: this end's own follows the accepted
// ones, one up per frame it signs, and would wrap past 2^48 (2^40 units: years of frames)
#define TS_MAX ((UINT64_C(1) << 48) - (UINT64_C(1) << 40))

enum { OK_SIGNED = 0, OK_UNSIGNED = 1, BAD_CRC = 2, BAD_SIGNATURE = 3, REPLAY = 4, NO_KEY = 5 };

// --- X.25 CRC (MAVLink's crc_accumulate) ------------------------------------------------------
static uint16_t crc_acc(uint16_t crc, uint8_t b) {
    uint8_t tmp = b ^ (uint8_t)(crc & 0xff);
    tmp ^= (uint8_t)(tmp << 4);
    return (crc >> 8) ^ ((uint16_t)tmp << 8) ^ ((uint16_t)tmp << 3) ^ (tmp >> 4);
}

static uint16_t frame_crc(const uint8_t *f, size_t plen, uint8_t extra) {
    uint16_t crc = 0xffff;
    for (size_t i = 1; i < HEADER_LEN + plen; ++i) {
        crc = crc_acc(crc, f[i]);
    }
    return crc_acc(crc, extra);
}

// --- SHA-256 (FIPS 180-4), just enough for the signature --------------------------------------
typedef struct { uint32_t h[8]; uint8_t block[64]; size_t fill; uint64_t total; } sha256_t;

static const uint32_t K256[64] = {
    0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4, 0xab1c5ed5,
    0xd807aa98, 0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe, 0x9bdc06a7, 0xc19bf174,
    0xe49b69c1, 0xefbe4786, 0x0fc19dc6, 0x240ca1cc, 0x2de92c6f, 0x4a7484aa, 0x5cb0a9dc, 0x76f988da,
    0x983e5152, 0xa831c66d, 0xb00327c8, 0xbf597fc7, 0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967,
    0x27b70a85, 0x2e1b2138, 0x4d2c6dfc, 0x53380d13, 0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85,
    0xa2bfe8a1, 0xa81a664b, 0xc24b8b70, 0xc76c51a3, 0xd192e819, 0xd6990624, 0xf40e3585, 0x106aa070,
    0x19a4c116, 0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a, 0x5b9cca4f, 0x682e6ff3,
    0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7, 0xc67178f2,
};

#define ROR(x, n) (((x) >> (n)) | ((x) << (32 - (n))))

// the firmware is built -Os; the hash of every signed frame is the link's hot spot
__attribute__((optimize("O2"))) static void sha256_block(sha256_t *s, const uint8_t *p) {
    uint32_t w[64], a, b, c, d, e, f, g, h;
    for (int i = 0; i < 16; ++i) {
        w[i] = ((uint32_t)p[4 * i] << 24) | ((uint32_t)p[4 * i + 1] << 16)
            | ((uint32_t)p[4 * i + 2] << 8) | p[4 * i + 3];
    }
    for (int i = 16; i < 64; ++i) {
        uint32_t s0 = ROR(w[i - 15], 7) ^ ROR(w[i - 15], 18) ^ (w[i - 15] >> 3);
        uint32_t s1 = ROR(w[i - 2], 17) ^ ROR(w[i - 2], 19) ^ (w[i - 2] >> 10);
        w[i] = w[i - 16] + s0 + w[i - 7] + s1;
    }
    a = s->h[0]; b = s->h[1]; c = s->h[2]; d = s->h[3];
    e = s->h[4]; f = s->h[5]; g = s->h[6]; h = s->h[7];
    for (int i = 0; i < 64; ++i) {
        uint32_t t1 = h + (ROR(e, 6) ^ ROR(e, 11) ^ ROR(e, 25)) + ((e & f) ^ (~e & g)) + K256[i]
            + w[i];
        uint32_t t2 = (ROR(a, 2) ^ ROR(a, 13) ^ ROR(a, 22)) + ((a & b) ^ (a & c) ^ (b & c));
        h = g; g = f; f = e; e = d + t1; d = c; c = b; b = a; a = t1 + t2;
    }
    s->h[0] += a; s->h[1] += b; s->h[2] += c; s->h[3] += d;
    s->h[4] += e; s->h[5] += f; s->h[6] += g; s->h[7] += h;
}

static void sha256_init(sha256_t *s) {
    static const uint32_t h0[8] = {0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a, 0x510e527f,
                                   0x9b05688c, 0x1f83d9ab, 0x5be0cd19};
    memcpy(s->h, h0, sizeof h0);
    s->fill = 0;
    s->total = 0;
}

static void sha256_update(sha256_t *s, const uint8_t *p, size_t n) {
    s->total += n;
    while (n > 0) {
        size_t take = 64 - s->fill < n ? 64 - s->fill : n;
        memcpy(s->block + s->fill, p, take);
        s->fill += take;
        p += take;
        n -= take;
        if (s->fill == 64) {
            sha256_block(s, s->block);
            s->fill = 0;
        }
    }
}

// the first 6 bytes of the digest: all a MAVLink signature keeps
static void sha256_first6(sha256_t *s, uint8_t *out) {
    uint64_t bits = s->total * 8;
    // the padding written into the block at once: 0x80, zeros to 56 bytes (into a second
    // block if the first has no room for the length), the length in bits, big-endian
    s->block[s->fill++] = 0x80;
    if (s->fill > 56) {
        memset(s->block + s->fill, 0, 64 - s->fill);
        sha256_block(s, s->block);
        s->fill = 0;
    }
    memset(s->block + s->fill, 0, 56 - s->fill);
    for (int i = 0; i < 8; ++i) {
        s->block[56 + i] = (uint8_t)(bits >> (56 - 8 * i));
    }
    sha256_block(s, s->block);
    for (int i = 0; i < 6; ++i) {
        out[i] = (uint8_t)(s->h[i / 4] >> (24 - 8 * (i % 4)));
    }
}

// signature = sha256(key + frame up to and including link_id and timestamp)[:6]
static void signature(const uint8_t *key, const uint8_t *frame, size_t len, uint8_t *out) {
    sha256_t s;
    sha256_init(&s);
    sha256_update(&s, key, 32);
    sha256_update(&s, frame, len);
    sha256_first6(&s, out);
}

static uint64_t get48(const uint8_t *p) {
    uint64_t v = 0;
    for (int i = 5; i >= 0; --i) {
        v = (v << 8) | p[i];
    }
    return v;
}

static void put48(uint8_t *p, uint64_t v) {
    for (int i = 0; i < 6; ++i) {
        p[i] = (uint8_t)(v >> (8 * i));
    }
}

// --- buffers ---------------------------------------------------------------------------------
static uint8_t *bytes_of(mp_obj_t obj, size_t *len, mp_uint_t flags) {
    mp_buffer_info_t info;
    mp_get_buffer_raise(obj, &info, flags);
    *len = info.len;
    return (uint8_t *)info.buf;
}

static double *doubles_of(mp_obj_t obj, size_t *len, mp_uint_t flags) {
    mp_buffer_info_t info;
    mp_get_buffer_raise(obj, &info, flags);
    if (info.typecode != 'd') {
        mp_raise_TypeError(MP_ERROR_TEXT("array('d') expected"));
    }
    *len = info.len / sizeof(double);
    return (double *)info.buf;
}

static void need(size_t have, size_t want) {
    if (want > have) {
        mp_raise_ValueError(MP_ERROR_TEXT("out of the buffer"));
    }
}

static size_t wire_size(int code) {
    switch (code) {
        case 'B': case 'b': return 1;
        case 'H': case 'h': return 2;
        case 'I': case 'i': case 'f': return 4;
        case 'Q': case 'q': case 'd': return 8;
    }
    mp_raise_ValueError(MP_ERROR_TEXT("type code"));
}

static void put_le(uint8_t *p, uint64_t v, size_t size) {
    for (size_t i = 0; i < size; ++i) {
        p[i] = (uint8_t)(v >> (8 * i));
    }
}

static uint64_t get_le(const uint8_t *p, size_t size) {
    uint64_t v = 0;
    for (size_t i = size; i-- > 0;) {
        v = (v << 8) | p[i];
    }
    return v;
}

static void put_value(uint8_t *p, double x, int code) {
    size_t size = wire_size(code);
    if (code == 'f') {
        float f = (float)x;
        uint32_t u;
        memcpy(&u, &f, 4);
        put_le(p, u, 4);
    } else if (code == 'd') {
        uint64_t u;
        memcpy(&u, &x, 8);
        put_le(p, u, 8);
    } else if (code == 'b' || code == 'h' || code == 'i' || code == 'q') {
        put_le(p, (uint64_t)(int64_t)x, size);
    } else {
        put_le(p, x > 0 ? (uint64_t)x : 0, size);
    }
}

static double get_value(const uint8_t *p, int code) {
    size_t size = wire_size(code);
    uint64_t u = get_le(p, size);
    if (code == 'f') {
        uint32_t u32 = (uint32_t)u;
        float f;
        memcpy(&f, &u32, 4);
        return f;
    }
    if (code == 'd') {
        double d;
        memcpy(&d, &u, 8);
        return d;
    }
    if (code == 'b' || code == 'h' || code == 'i') {
        uint64_t sign = (uint64_t)1 << (8 * size - 1);
        return (double)(int64_t)((u ^ sign) - sign);
    }
    return (double)u;
}

// putf(buf, off, src, start, count, code): src[start:start+count] (array('d')) onto the wire
static mp_obj_t tvmav_putf(size_t n_args, const mp_obj_t *args) {
    size_t blen, slen;
    uint8_t *b = bytes_of(args[0], &blen, MP_BUFFER_WRITE);
    size_t off = mp_obj_get_int(args[1]);
    const double *s = doubles_of(args[2], &slen, MP_BUFFER_READ);
    size_t start = mp_obj_get_int(args[3]), count = mp_obj_get_int(args[4]);
    int code = mp_obj_get_int(args[5]);
    size_t size = wire_size(code);
    need(slen, start + count);
    need(blen, off + count * size);
    for (size_t i = 0; i < count; ++i) {
        put_value(b + off + i * size, s[start + i], code);
    }
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvmav_putf_obj, 6, 6, tvmav_putf);

// getf(buf, off, dst, start, count, code): wire values into dst[start:start+count]
static mp_obj_t tvmav_getf(size_t n_args, const mp_obj_t *args) {
    size_t blen, dlen;
    const uint8_t *b = bytes_of(args[0], &blen, MP_BUFFER_READ);
    size_t off = mp_obj_get_int(args[1]);
    double *d = doubles_of(args[2], &dlen, MP_BUFFER_WRITE);
    size_t start = mp_obj_get_int(args[3]), count = mp_obj_get_int(args[4]);
    int code = mp_obj_get_int(args[5]);
    size_t size = wire_size(code);
    need(dlen, start + count);
    need(blen, off + count * size);
    for (size_t i = 0; i < count; ++i) {
        d[start + i] = get_value(b + off + i * size, code);
    }
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvmav_getf_obj, 6, 6, tvmav_getf);

// put(buf, off, value, code[, mul]): one number (a small int or a float; times `mul`, a small
// int, computed in 64 bits: e.g. a cycle count times its period in us) onto the wire
static mp_obj_t tvmav_put(size_t n_args, const mp_obj_t *args) {
    size_t blen;
    uint8_t *b = bytes_of(args[0], &blen, MP_BUFFER_WRITE);
    size_t off = mp_obj_get_int(args[1]);
    int code = mp_obj_get_int(args[3]);
    int64_t mul = n_args > 4 ? mp_obj_get_int(args[4]) : 1;
    need(blen, off + wire_size(code));
    if (mp_obj_is_small_int(args[2]) && code != 'f' && code != 'd') {
        int64_t v = (int64_t)MP_OBJ_SMALL_INT_VALUE(args[2]) * mul;
        put_le(b + off, (uint64_t)v, wire_size(code));
    } else {
        put_value(b + off, mp_obj_get_float(args[2]) * (double)mul, code);
    }
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvmav_put_obj, 4, 5, tvmav_put);

// copy(dst, doff, src, soff, count): bytes from src[soff:] to dst[doff:] (no slice objects)
static mp_obj_t tvmav_copy(size_t n_args, const mp_obj_t *args) {
    size_t dlen, slen;
    uint8_t *d = bytes_of(args[0], &dlen, MP_BUFFER_WRITE);
    size_t doff = mp_obj_get_int(args[1]);
    const uint8_t *s = bytes_of(args[2], &slen, MP_BUFFER_READ);
    size_t soff = mp_obj_get_int(args[3]), count = mp_obj_get_int(args[4]);
    need(dlen, doff + count);
    need(slen, soff + count);
    memmove(d + doff, s + soff, count);
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvmav_copy_obj, 5, 5, tvmav_copy);

// get(buf, off, code) -> int: one wire number as a small int (floats rounded, unsigned values
// kept to 30 bits so that they stay small ints on 32-bit ports)
static mp_obj_t tvmav_get(mp_obj_t buf_in, mp_obj_t off_in, mp_obj_t code_in) {
    size_t blen;
    const uint8_t *b = bytes_of(buf_in, &blen, MP_BUFFER_READ);
    size_t off = mp_obj_get_int(off_in);
    int code = mp_obj_get_int(code_in);
    need(blen, off + wire_size(code));
    double v = get_value(b + off, code);
    if (!(v - v == 0)) {
        return MP_OBJ_NEW_SMALL_INT(-1);
    }
    if (v > 0x3FFFFFFF || v < -0x3FFFFFFF) {
        return MP_OBJ_NEW_SMALL_INT(code == 'f' || code == 'd' ? -1 :
            (mp_int_t)((uint64_t)v & 0x3FFFFFFF));
    }
    return MP_OBJ_NEW_SMALL_INT((mp_int_t)(v < 0 ? v - 0.5 : v + 0.5));
}
static MP_DEFINE_CONST_FUN_OBJ_3(tvmav_get_obj, tvmav_get);

// zero(buf, off, count)
static mp_obj_t tvmav_zero(mp_obj_t buf_in, mp_obj_t off_in, mp_obj_t count_in) {
    size_t blen;
    uint8_t *b = bytes_of(buf_in, &blen, MP_BUFFER_WRITE);
    size_t off = mp_obj_get_int(off_in), count = mp_obj_get_int(count_in);
    need(blen, off + count);
    memset(b + off, 0, count);
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_3(tvmav_zero_obj, tvmav_zero);

// find(names, buf, off) -> the index of the 16-byte id at buf[off:off+16] among `names`
// (k ids of 16 bytes, NUL padded), or -1
static mp_obj_t tvmav_find(mp_obj_t names_in, mp_obj_t buf_in, mp_obj_t off_in) {
    size_t nlen, blen;
    const uint8_t *names = bytes_of(names_in, &nlen, MP_BUFFER_READ);
    const uint8_t *b = bytes_of(buf_in, &blen, MP_BUFFER_READ);
    size_t off = mp_obj_get_int(off_in);
    need(blen, off + 16);
    for (size_t i = 0; i + 16 <= nlen; i += 16) {
        if (memcmp(names + i, b + off, 16) == 0) {
            return MP_OBJ_NEW_SMALL_INT(i / 16);
        }
    }
    return MP_OBJ_NEW_SMALL_INT(-1);
}
static MP_DEFINE_CONST_FUN_OBJ_3(tvmav_find_obj, tvmav_find);

// within(x, i, lo, hi) -> bool: x[i] finite and lo[i] <= x[i] <= hi[i]
static mp_obj_t tvmav_within(size_t n_args, const mp_obj_t *args) {
    size_t xl, ll, hl;
    const double *x = doubles_of(args[0], &xl, MP_BUFFER_READ);
    size_t i = mp_obj_get_int(args[1]);
    const double *lo = doubles_of(args[2], &ll, MP_BUFFER_READ);
    const double *hi = doubles_of(args[3], &hl, MP_BUFFER_READ);
    need(xl, i + 1);
    need(ll, i + 1);
    need(hl, i + 1);
    return mp_obj_new_bool(x[i] - x[i] == 0 && x[i] >= lo[i] && x[i] <= hi[i]);
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvmav_within_obj, 4, 4, tvmav_within);

// outside(x, lo, hi) -> the first j with x[j] outside [lo[j], hi[j]] (or not finite), or -1
static mp_obj_t tvmav_outside(mp_obj_t x_in, mp_obj_t lo_in, mp_obj_t hi_in) {
    size_t xl, ll, hl;
    const double *x = doubles_of(x_in, &xl, MP_BUFFER_READ);
    const double *lo = doubles_of(lo_in, &ll, MP_BUFFER_READ);
    const double *hi = doubles_of(hi_in, &hl, MP_BUFFER_READ);
    need(ll, xl);
    need(hl, xl);
    for (size_t j = 0; j < xl; ++j) {
        if (!(x[j] >= lo[j] && x[j] <= hi[j])) {
            return MP_OBJ_NEW_SMALL_INT(j);
        }
    }
    return MP_OBJ_NEW_SMALL_INT(-1);
}
static MP_DEFINE_CONST_FUN_OBJ_3(tvmav_outside_obj, tvmav_outside);

// --- signing state ---------------------------------------------------------------------------
static uint8_t *state_of(mp_obj_t st_in) {
    size_t len;
    uint8_t *st = bytes_of(st_in, &len, MP_BUFFER_WRITE);
    need(len, STATE_LEN);
    return st;
}

// set_key(st, key, link_id, timestamp6): the secret key (32 bytes), this end's link id and its
// first signing timestamp (6 bytes LE, 10 us units since 2015-01-01); clears the streams
static mp_obj_t tvmav_set_key(size_t n_args, const mp_obj_t *args) {
    uint8_t *st = state_of(args[0]);
    size_t klen, tlen;
    const uint8_t *key = bytes_of(args[1], &klen, MP_BUFFER_READ);
    const uint8_t *ts = bytes_of(args[3], &tlen, MP_BUFFER_READ);
    if (klen != 32 || tlen != 6) {
        mp_raise_ValueError(MP_ERROR_TEXT("key: 32 bytes, timestamp: 6"));
    }
    memset(st, 0, STATE_LEN);
    memcpy(st + ST_KEY, key, 32);
    st[ST_LINK] = mp_obj_get_int(args[2]);
    st[ST_HAS_KEY] = 1;
    memcpy(st + ST_TS, ts, 6);
    return mp_const_none;
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvmav_set_key_obj, 4, 4, tvmav_set_key);

// finish(buf, off, plen, msgid, crc_extra, seq, sysid, compid, st) -> frame length: the frame
// at buf[off]; its payload (buf[off+10:off+10+plen], written by the caller) trimmed of trailing zeros as MAVLink 2 does, the
// header, the CRC and, with a key in `st`, the signature (the timestamp then advances by 1)
static mp_obj_t tvmav_finish(size_t n_args, const mp_obj_t *args) {
    size_t blen;
    uint8_t *f = bytes_of(args[0], &blen, MP_BUFFER_WRITE);
    size_t off = mp_obj_get_int(args[1]);
    size_t plen = mp_obj_get_int(args[2]);
    mp_int_t msgid = mp_obj_get_int(args[3]);
    uint8_t extra = mp_obj_get_int(args[4]);
    uint8_t *st = args[8] == mp_const_none ? NULL : state_of(args[8]);
    int sign = st != NULL && st[ST_HAS_KEY];
    need(blen, off + HEADER_LEN + plen + 2 + (sign ? SIG_LEN : 0));
    f += off;
    while (plen > 1 && f[HEADER_LEN + plen - 1] == 0) {
        --plen;
    }
    f[0] = 0xFD;
    f[1] = plen;
    f[2] = sign ? IFLAG_SIGNED : 0;
    f[3] = 0;
    f[4] = mp_obj_get_int(args[5]);
    f[5] = mp_obj_get_int(args[6]);
    f[6] = mp_obj_get_int(args[7]);
    f[7] = msgid & 0xff;
    f[8] = (msgid >> 8) & 0xff;
    f[9] = (msgid >> 16) & 0xff;
    uint16_t crc = frame_crc(f, plen, extra);
    size_t n = HEADER_LEN + plen;
    f[n++] = crc & 0xff;
    f[n++] = crc >> 8;
    if (sign) {
        f[n] = st[ST_LINK];
        memcpy(f + n + 1, st + ST_TS, 6);
        signature(st + ST_KEY, f, n + 7, f + n + 7);
        put48(st + ST_TS, get48(st + ST_TS) + 1);
        n += SIG_LEN;
    }
    return MP_OBJ_NEW_SMALL_INT(n);
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvmav_finish_obj, 9, 9, tvmav_finish);

// frame_len(buf, off, avail) -> the length of the MAVLink 2 frame at buf[off], or -1 when the
// bytes there are not the start of a whole one
static mp_obj_t tvmav_frame_len(mp_obj_t buf_in, mp_obj_t off_in, mp_obj_t avail_in) {
    size_t blen;
    const uint8_t *b = bytes_of(buf_in, &blen, MP_BUFFER_READ);
    size_t off = mp_obj_get_int(off_in), avail = mp_obj_get_int(avail_in);
    if (avail > blen || off + HEADER_LEN > avail || b[off] != 0xFD
        || (b[off + 2] & ~IFLAG_SIGNED) != 0) {
        return MP_OBJ_NEW_SMALL_INT(-1);
    }
    size_t n = HEADER_LEN + b[off + 1] + 2 + ((b[off + 2] & IFLAG_SIGNED) ? SIG_LEN : 0);
    return MP_OBJ_NEW_SMALL_INT(off + n <= avail ? (mp_int_t)n : -1);
}
static MP_DEFINE_CONST_FUN_OBJ_3(tvmav_frame_len_obj, tvmav_frame_len);

// accept(st, buf, off, crc_extra) -> OK_SIGNED, OK_UNSIGNED, BAD_CRC, BAD_SIGNATURE, REPLAY or
// NO_KEY, for the whole frame at buf[off] (frame_len said so). A good signature whose
// timestamp is newer than the last of its (sysid, compid, link_id) stream is OK_SIGNED; the
// stream's timestamp and this end's own (never behind what it has accepted) advance then.
static mp_obj_t tvmav_accept(size_t n_args, const mp_obj_t *args) {
    uint8_t *st = state_of(args[0]);
    size_t blen;
    const uint8_t *f = bytes_of(args[1], &blen, MP_BUFFER_READ);
    size_t off = mp_obj_get_int(args[2]);
    uint8_t extra = mp_obj_get_int(args[3]);
    need(blen, off + HEADER_LEN);
    f += off;
    size_t plen = f[1];
    int signed_ = f[2] & IFLAG_SIGNED;
    need(blen, off + HEADER_LEN + plen + 2 + (signed_ ? SIG_LEN : 0));
    uint16_t crc = frame_crc(f, plen, extra);
    const uint8_t *c = f + HEADER_LEN + plen;
    if (c[0] != (crc & 0xff) || c[1] != (crc >> 8)) {
        return MP_OBJ_NEW_SMALL_INT(BAD_CRC);
    }
    if (!signed_) {
        return MP_OBJ_NEW_SMALL_INT(OK_UNSIGNED);
    }
    if (!st[ST_HAS_KEY]) {
        return MP_OBJ_NEW_SMALL_INT(NO_KEY);
    }
    const uint8_t *sig = c + 2;   // link_id, timestamp[6], signature[6]
    uint8_t mine[6];
    signature(st + ST_KEY, f, HEADER_LEN + plen + 2 + 7, mine);
    if (memcmp(mine, sig + 7, 6) != 0) {
        return MP_OBJ_NEW_SMALL_INT(BAD_SIGNATURE);
    }
    uint64_t ts = get48(sig + 1);
    if (ts >= TS_MAX) {
        return MP_OBJ_NEW_SMALL_INT(BAD_SIGNATURE);
    }
    uint8_t *slot = NULL, *oldest = NULL;
    for (int i = 0; i < STREAMS; ++i) {
        uint8_t *e = st + ST_STREAMS + i * STREAM_LEN;
        if (e[0] && e[1] == f[5] && e[2] == f[6] && e[3] == sig[0]) {
            slot = e;
            break;
        }
        if (oldest == NULL || !e[0] || (oldest[0] && get48(e + 4) < get48(oldest + 4))) {
            oldest = e;
        }
    }
    if (slot != NULL && ts <= get48(slot + 4)) {
        return MP_OBJ_NEW_SMALL_INT(REPLAY);
    }
    if (slot == NULL) {   // a new stream (or the table full: the stalest one is forgotten)
        slot = oldest;
        slot[0] = 1;
        slot[1] = f[5];
        slot[2] = f[6];
        slot[3] = sig[0];
    }
    put48(slot + 4, ts);
    if (ts > get48(st + ST_TS)) {
        put48(st + ST_TS, ts);
    }
    return MP_OBJ_NEW_SMALL_INT(OK_SIGNED);
}
static MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvmav_accept_obj, 4, 4, tvmav_accept);

// send_n(sock, buf, n): buf[0:n] as one datagram (a memoryview slice would allocate)
static mp_obj_t tvmav_send_n(mp_obj_t sock_in, mp_obj_t buf_in, mp_obj_t n_in) {
    size_t blen;
    const uint8_t *b = bytes_of(buf_in, &blen, MP_BUFFER_READ);
    size_t n = mp_obj_get_int(n_in);
    need(blen, n);
    int err;
    mp_stream_rw(sock_in, (void *)b, n, &err, MP_STREAM_RW_WRITE | MP_STREAM_RW_ONCE);
    if (err != 0 && !mp_is_nonblocking_error(err)) {
        return MP_OBJ_NEW_SMALL_INT(-err);
    }
    return MP_OBJ_NEW_SMALL_INT(err ? 0 : (mp_int_t)n);
}
static MP_DEFINE_CONST_FUN_OBJ_3(tvmav_send_n_obj, tvmav_send_n);

static const mp_rom_map_elem_t tvmav_module_globals_table[] = {
    { MP_ROM_QSTR(MP_QSTR___name__), MP_ROM_QSTR(MP_QSTR_tvmav) },
    { MP_ROM_QSTR(MP_QSTR_putf), MP_ROM_PTR(&tvmav_putf_obj) },
    { MP_ROM_QSTR(MP_QSTR_getf), MP_ROM_PTR(&tvmav_getf_obj) },
    { MP_ROM_QSTR(MP_QSTR_put), MP_ROM_PTR(&tvmav_put_obj) },
    { MP_ROM_QSTR(MP_QSTR_get), MP_ROM_PTR(&tvmav_get_obj) },
    { MP_ROM_QSTR(MP_QSTR_zero), MP_ROM_PTR(&tvmav_zero_obj) },
    { MP_ROM_QSTR(MP_QSTR_copy), MP_ROM_PTR(&tvmav_copy_obj) },
    { MP_ROM_QSTR(MP_QSTR_find), MP_ROM_PTR(&tvmav_find_obj) },
    { MP_ROM_QSTR(MP_QSTR_within), MP_ROM_PTR(&tvmav_within_obj) },
    { MP_ROM_QSTR(MP_QSTR_outside), MP_ROM_PTR(&tvmav_outside_obj) },
    { MP_ROM_QSTR(MP_QSTR_set_key), MP_ROM_PTR(&tvmav_set_key_obj) },
    { MP_ROM_QSTR(MP_QSTR_finish), MP_ROM_PTR(&tvmav_finish_obj) },
    { MP_ROM_QSTR(MP_QSTR_frame_len), MP_ROM_PTR(&tvmav_frame_len_obj) },
    { MP_ROM_QSTR(MP_QSTR_accept), MP_ROM_PTR(&tvmav_accept_obj) },
    { MP_ROM_QSTR(MP_QSTR_send_n), MP_ROM_PTR(&tvmav_send_n_obj) },
    { MP_ROM_QSTR(MP_QSTR_STATE_LEN), MP_ROM_INT(STATE_LEN) },
    { MP_ROM_QSTR(MP_QSTR_OK_SIGNED), MP_ROM_INT(OK_SIGNED) },
    { MP_ROM_QSTR(MP_QSTR_OK_UNSIGNED), MP_ROM_INT(OK_UNSIGNED) },
    { MP_ROM_QSTR(MP_QSTR_BAD_CRC), MP_ROM_INT(BAD_CRC) },
    { MP_ROM_QSTR(MP_QSTR_BAD_SIGNATURE), MP_ROM_INT(BAD_SIGNATURE) },
    { MP_ROM_QSTR(MP_QSTR_REPLAY), MP_ROM_INT(REPLAY) },
    { MP_ROM_QSTR(MP_QSTR_NO_KEY), MP_ROM_INT(NO_KEY) },
};
static MP_DEFINE_CONST_DICT(tvmav_module_globals, tvmav_module_globals_table);

const mp_obj_module_t tvmav_user_cmodule = {
    .base = { &mp_type_module },
    .globals = (mp_obj_dict_t *)&tvmav_module_globals,
};

MP_REGISTER_MODULE(MP_QSTR_tvmav, tvmav_user_cmodule);
