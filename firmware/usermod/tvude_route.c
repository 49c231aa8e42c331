// The CAN frames of a cycle in one call each way (the per-frame bytecode of dispatching,
// copying and sending was half the firmware's cycle). Received frames are records of one
// buffer, `rec` bytes each: the id (uint32, little endian; 0xFFFFFFFF for a frame that is not
// this arm's: extended, RTR, another bus), the data length (byte 4), the data from byte 8
// (fw_drives.put_record writes them).
#include "modtvude.h"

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
MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_fx_route_obj, 4, 4, tvude_fx_route);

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
MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_can_recv_all_obj, 6, 6, tvude_can_recv_all);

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
MP_DEFINE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_send_all_obj, 4, 4, tvude_send_all);
