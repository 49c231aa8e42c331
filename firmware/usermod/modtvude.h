// The `tvude` module's private header: what its files share (modtvude.c lists them). Not
// installed with the core; no file outside this folder includes it.
#ifndef TVUDE_MODTVUDE_H
#define TVUDE_MODTVUDE_H

#include <string.h>

#include "py/mphal.h"
#include "py/obj.h"
#include "py/runtime.h"
#include "py/smallint.h"

#include "tvude.h"

#if TVUDE_SINGLE_PRECISION
#define TVUDE_TYPECODE 'f'
#else
#define TVUDE_TYPECODE 'd'
#endif

// tvude_buffers.c: typed views of Python buffers, in place (the codec, the routing, Feedback,
// all_finite)
tvude_real *tvude_any_buffer(mp_obj_t obj, size_t *len, mp_uint_t flags);
uint8_t *tvude_bytes(mp_obj_t obj, size_t *len, mp_uint_t flags);
const int32_t *tvude_int32s(mp_obj_t obj, size_t *len);

// tvude_codec.c: the records' little-endian fields (fx_unpack's, and fx_route's)
void tvude_check_field(size_t count, size_t stride, size_t offset, size_t nbytes,
    size_t len);
int64_t tvude_field(const uint8_t *f, size_t nbytes, bool is_signed);

// the module's types (Controller, Stats, Feedback): TVUDE_TYPE(Name, prefix) defines
// tvude_type_<Name> (Python name <Name>), made by <prefix>_make_new, its methods the entries
// of <prefix>_locals_dict_table. TVUDE_INT_ATTR_TYPE(Name, prefix) the same with read-only
// int attributes: <prefix>_int_attrs, a table of tvude_int_attr_t (an attribute's name and its
// word in the object), read by tvude_int_attr (modtvude.c); a name not in it is a method.
#define TVUDE_TYPE(Name, prefix) \
    static MP_DEFINE_CONST_DICT(prefix##_locals_dict, prefix##_locals_dict_table); \
    MP_DEFINE_CONST_OBJ_TYPE(tvude_type_##Name, MP_QSTR_##Name, MP_TYPE_FLAG_NONE, \
        make_new, prefix##_make_new, locals_dict, &prefix##_locals_dict)
#define TVUDE_INT_ATTR_TYPE(Name, prefix) \
    static void prefix##_attr(mp_obj_t self_in, qstr attr, mp_obj_t *dest) { \
        tvude_int_attr(self_in, attr, dest, prefix##_int_attrs, \
            MP_ARRAY_SIZE(prefix##_int_attrs)); \
    } \
    static MP_DEFINE_CONST_DICT(prefix##_locals_dict, prefix##_locals_dict_table); \
    MP_DEFINE_CONST_OBJ_TYPE(tvude_type_##Name, MP_QSTR_##Name, MP_TYPE_FLAG_NONE, \
        make_new, prefix##_make_new, attr, prefix##_attr, locals_dict, &prefix##_locals_dict)

// a read-only int attribute: its name, and the offset of its field in the object (an
// mp_int_t, or a size_t: the same word)
typedef struct _tvude_int_attr_t {
    qstr name;
    size_t offset;
} tvude_int_attr_t;
void tvude_int_attr(mp_obj_t self_in, qstr attr, mp_obj_t *dest,
    const tvude_int_attr_t *attrs, size_t count);

// what the module's globals table (modtvude.c) names, by the file that defines it
extern const mp_obj_type_t tvude_type_Controller;           // tvude_controller.c
MP_DECLARE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_fx_load_obj);    // tvude_codec.c
MP_DECLARE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_fx_store_obj);
MP_DECLARE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_fx_unpack_obj);
MP_DECLARE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_fx_pack_obj);
MP_DECLARE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_fx_bits_obj);
MP_DECLARE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_fx_fill_obj);
MP_DECLARE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_fx_route_obj);   // tvude_route.c
MP_DECLARE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_can_recv_all_obj);
MP_DECLARE_CONST_FUN_OBJ_VAR_BETWEEN(tvude_send_all_obj);
extern const mp_obj_type_t tvude_type_Stats;                // tvude_stats.c
extern const mp_obj_type_t tvude_type_Feedback;             // tvude_feedback.c

#endif // TVUDE_MODTVUDE_H
