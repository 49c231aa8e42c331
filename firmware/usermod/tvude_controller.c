// tvude.Controller (and its bound Step): the generated TvUDE control core as a Python type.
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
#include "modtvude.h"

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
TVUDE_TYPE(Controller, tvude_controller);
