// Typed views of Python buffers (the buffer protocol, read and written in place: nothing
// allocated), for the module's functions and types; tvude_controller.c has its own of an
// exact length.
#include "modtvude.h"

// A writable/readable buffer of tvude_real of any length; *len gets the count.
tvude_real *tvude_any_buffer(mp_obj_t obj, size_t *len, mp_uint_t flags) {
    mp_buffer_info_t info;
    mp_get_buffer_raise(obj, &info, flags);
    if (info.typecode != TVUDE_TYPECODE) {
        mp_raise_msg_varg(&mp_type_ValueError, MP_ERROR_TEXT("expected array('%c')"),
            TVUDE_TYPECODE);
    }
    *len = info.len / sizeof(tvude_real);
    return (tvude_real *)info.buf;
}

// The writable/readable bytes of a buffer; *len gets their count.
uint8_t *tvude_bytes(mp_obj_t obj, size_t *len, mp_uint_t flags) {
    mp_buffer_info_t info;
    mp_get_buffer_raise(obj, &info, flags);
    *len = info.len;
    return (uint8_t *)info.buf;
}

// The int32 values of an array('i') (or 'I'); *len gets their count.
const int32_t *tvude_int32s(mp_obj_t obj, size_t *len) {
    mp_buffer_info_t info;
    mp_get_buffer_raise(obj, &info, MP_BUFFER_READ);
    if (info.typecode != 'i' && info.typecode != 'I') {
        mp_raise_ValueError(MP_ERROR_TEXT("expected array('i')"));
    }
    *len = info.len / sizeof(int32_t);
    return (const int32_t *)info.buf;
}
