// MicroPython user C module `tvude`: the generated TvUDE control core as a Python type, and
// the C the firmware's loop calls so that it runs with the heap locked. One job a file:
//
//   modtvude.c          the module: its globals table (the names `import tvude` gives; the
//                       modes and status bits are filled in from codegen/names.py at its
//                       marked line: firmware/usermod.py), all_finite, recv_once; the types'
//                       read-only int attributes (tvude_int_attr)
//   modtvude.h          what the files share: buffer views, the codec's field helpers, the
//                       types' definition (TVUDE_TYPE), the objects this table names
//   tvude_buffers.c     typed views of Python buffers (tvude_any_buffer, _bytes, _int32s)
//   tvude_controller.c  Controller (step, bind and its Step, parameters, mode, diagnostics)
//   tvude_codec.c       the fixed-point codec: fx_load, fx_store, fx_unpack, fx_pack, fx_bits,
//                       fx_fill
//   tvude_route.c       the CAN frames of a cycle: fx_route, can_recv_all, send_all
//   tvude_stats.c       Stats, the loop's timing statistics
//   tvude_feedback.c    Feedback, each drive's feedback age and the stuck-encoder test
#include "modtvude.h"
#include "py/stream.h"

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

// the attr slot of a TVUDE_INT_ATTR_TYPE: `attr` read from its table (stored or deleted:
// refused, read-only), any other name looked up in the locals dict (the methods)
void tvude_int_attr(mp_obj_t self_in, qstr attr, mp_obj_t *dest,
    const tvude_int_attr_t *attrs, size_t count) {
    MP_STATIC_ASSERT(sizeof(size_t) == sizeof(mp_int_t)); // a field read as one word
    if (dest[0] != MP_OBJ_NULL) {
        return; // read-only
    }
    for (size_t i = 0; i < count; ++i) {
        if (attrs[i].name == attr) {
            mp_int_t v;
            memcpy(&v, (const char *)MP_OBJ_TO_PTR(self_in) + attrs[i].offset, sizeof v);
            dest[0] = MP_OBJ_NEW_SMALL_INT(v);
            return;
        }
    }
    dest[1] = MP_OBJ_SENTINEL; // the methods, from the locals dict
}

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
