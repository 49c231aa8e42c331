// Stats(period_us, window): the loop's timing statistics in C, as fw_stats.Stats (its Python
// twin, kept for the interpreter without this module, defines them): two calls a cycle with
// no bytecode inside. Read-only attributes: nominal, mean, jitter, max_exec, overruns.
#include "modtvude.h"

typedef struct _tvude_stats_obj_t {
    mp_obj_base_t base;
    mp_int_t nominal, window, last, sum, count, mean, jitter, max_exec, overruns;
    mp_uint_t begun;   // mp_hal_ticks_us() at the last tick: done()'s start
    bool started;
} tvude_stats_obj_t;

static const tvude_int_attr_t tvude_stats_int_attrs[] = {
    { MP_QSTR_nominal, offsetof(tvude_stats_obj_t, nominal) },
    { MP_QSTR_mean, offsetof(tvude_stats_obj_t, mean) },
    { MP_QSTR_jitter, offsetof(tvude_stats_obj_t, jitter) },
    { MP_QSTR_max_exec, offsetof(tvude_stats_obj_t, max_exec) },
    { MP_QSTR_overruns, offsetof(tvude_stats_obj_t, overruns) },
};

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

static const mp_rom_map_elem_t tvude_stats_locals_dict_table[] = {
    { MP_ROM_QSTR(MP_QSTR_tick), MP_ROM_PTR(&tvude_stats_tick_obj) },
    { MP_ROM_QSTR(MP_QSTR_done), MP_ROM_PTR(&tvude_stats_done_obj) },
};
TVUDE_INT_ATTR_TYPE(Stats, tvude_stats);
