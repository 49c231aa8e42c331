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
