/* steploop.c -- the master's fixed-step loop in C: Jacobi and Gauss-Seidel over FMI 2.0 and 3.0 binaries.
 *
 * A Python extension module (orchestrator._steploop), compiled on first use by
 * compiled.py into the trusted cache. It holds no decision of its own: algorithms.py's Stepper
 * builds a Loop from its Slots (value references, function addresses, decimation factors, which
 * outputs are held or of direct feedthrough, the Gauss-Seidel order, the Jacobi transfers, the
 * grid's segments, the recorded outputs) and runs it; the Python loops of algorithms.py are the
 * reference whose semantics this file repeats step for step (and the tests compare bit for bit).
 *
 *     loop = Loop(algorithm, slots, order, transfers, segments, start_ns, step_ns, last,
 *                 recorded, timing, worst_success, ended_type)
 *     rows = loop.run(buffer, max_steps)   # float64 (k, 1 + len(recorded)): time, then the values
 *
 * run() takes steps until the buffer is full, max_steps were taken, the grid is done
 * (loop.state == DONE) or a component ended the simulation (ENDED: loop.ended, loop.t,
 * loop.t_next); it returns the rows it wrote. Values live here as doubles (an fmi2Integer or
 * fmi2Boolean is exact in one); loop.outputs(i) gives a slot's current outputs as Python values.
 *
 * A status above worst_success calls the slot's on_failure(function, status), which raises (the
 * adapter's status boundary, fmu.py); so does an fmi3DoStep that returns any of its Boolean
 * outputs set, with on_failure("fmi3DoStep", status, eventHandlingNeeded, terminateSimulation,
 * earlyReturn, lastSuccessfulTime): the adapter judges those, not this file. An ended_type
 * exception (fmi2DoStep's Discard with fmi2Terminated, fmi3DoStep's terminateSimulation) is
 * noted and the step finished, as the Python loop does; anything else stops
 * run() with that exception, loop.current and loop.step naming the slot and the base step being
 * taken, loop.rows the rows written before it. Signals are checked before every step (Ctrl-C
 * stops the loop between two steps, with KeyboardInterrupt); the GIL is released around the
 * calls of an FMU that does not host Python and, whatever the FMUs, every 64 steps so that
 * other threads run.
 *
 * It also holds the FMUs' logger (logger_address(), set_logger(dispatch)): fmi2CallbackLogger is
 * variadic, which ctypes cannot take, so this C function formats the message (vsnprintf) and
 * passes it on to dispatch(env, instance_name, status, category, message), with the GIL.
 *
 * Build (compiled.py):  cc -O2 -shared -fPIC -I<python include> steploop.c -o _steploop<ext suffix>
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stdio.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

/* The value kinds: FMI 2.0's fmi2Real, fmi2Integer and fmi2Boolean (an int), then FMI 3.0's
 * types, each exact in a double; an FMI 3.0 slot's calls take the number of values too. */
enum { REAL = 0, INTEGER = 1, BOOLEAN = 2, F3_FLOAT64, F3_FLOAT32, F3_INT8, F3_UINT8, F3_INT16, F3_UINT16,
       F3_INT32, F3_UINT32, F3_BOOLEAN, LAST_KIND = F3_BOOLEAN };
enum { JACOBI = 0, GAUSS_SEIDEL = 1 };
enum { RUNNING = 0, DONE = 1, ENDED = 2 };

typedef int (*DoStepFn)(void *, double, double, int);
typedef int (*RealFn)(void *, const unsigned int *, size_t, double *);
typedef int (*IntFn)(void *, const unsigned int *, size_t, int *); /* fmi2Integer and fmi2Boolean are int */
typedef int (*Values3Fn)(void *, const unsigned int *, size_t, void *, size_t); /* fmi3Get/Set<Type> */
typedef int (*DoStep3Fn)(void *, double, double, bool, bool *, bool *, bool *, double *);

/* A kind's class: REAL, INTEGER or BOOLEAN (what Python gets) */
static int value_class(int kind) {
    if (kind <= BOOLEAN) return kind;
    if (kind <= F3_FLOAT32) return REAL;
    return kind == F3_BOOLEAN ? BOOLEAN : INTEGER;
}

typedef struct {
    int kind;
    void *fn;
    char name[24]; /* fmi2GetReal, ..., for on_failure */
    unsigned int *vr;
    Py_ssize_t *pos; /* positions in the slot's inputs (set) or outputs (get) */
    Py_ssize_t n;
    double *dbuf;
    int *ibuf;
    void *raw; /* an FMI 3.0 plan's values, 8 bytes each at most */
} Plan;

typedef struct {
    void *instance;
    DoStepFn do_step;
    DoStep3Fn do_step3; /* an FMI 3.0 slot's, else NULL */
    int release_gil;
    int64_t factor;
    Plan *sets, *gets, *throughs;
    Py_ssize_t n_sets, n_gets, n_throughs, n_in, n_out;
    double *in_values;          /* Jacobi: the held inputs; Gauss-Seidel: gathered before the set */
    Py_ssize_t *src_slot, *src_pos;
    double *outputs, *pending;  /* what the others see now; read after the step, not yet visible */
    char *held;
    int *out_kind;
    int all_held, any_held, has_pending;
    PyObject *on_failure;
    int64_t ns_set, ns_step, ns_get, calls;
} Slot;

typedef struct { int64_t k; Py_ssize_t dst, pin, src, pos; } Transfer;
typedef struct { int64_t t0, dt, m, offset, modulus; } Segment;

typedef struct {
    PyObject_HEAD
    int algorithm, timing, worst_success, state;
    Slot *slots;
    Py_ssize_t n_slots;
    Py_ssize_t *order;
    Py_ssize_t n_order;
    Transfer *transfers;
    Py_ssize_t n_transfers;
    Segment *segments;
    Py_ssize_t n_segments;
    int64_t start_ns, step_ns, last;
    Py_ssize_t *rec_slot, *rec_pos, n_rec;
    PyObject *ended_type;
    /* position: segment, step within it, base steps taken, time reached (s) */
    Py_ssize_t seg;
    int64_t i, n, step; /* step: the base step being taken (n at its start), for errors */
    double t, t_end_step;
    Py_ssize_t current, rows;
    int64_t timed_calls;
    /* components that ended the simulation in the last step, in the order they stepped */
    Py_ssize_t *ended_slot;
    double *ended_time;
    char *ended_has_time;
    Py_ssize_t n_ended;
} Loop;

/* -- time ------------------------------------------------------------------------------------ */

/* ns / 1e9 rounded to the nearest double, as Python's int / int (true division) gives it: a plain
 * division where ns is exact in a double, else the quotient to 61 bits with a sticky bit. */
static double ns_to_s(int64_t ns) {
    const int64_t exact = (int64_t)1 << 53;
    if (ns >= -exact && ns <= exact) return (double)ns / 1e9;
    int negative = ns < 0;
    uint64_t a = negative ? (uint64_t)0 - (uint64_t)ns : (uint64_t)ns;
    int bits = 64 - __builtin_clzll(a);
    int shift = 91 - bits; /* the quotient lies in [2^60, 2^62) */
    unsigned __int128 num = (unsigned __int128)a << shift;
    uint64_t q = (uint64_t)(num / 1000000000u), r = (uint64_t)(num % 1000000000u);
    double d = ldexp((double)(int64_t)(q | (r != 0)), -shift);
    return negative ? -d : d;
}

static inline int64_t now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

/* -- the calls ------------------------------------------------------------------------------- */

/* A status worse than success: on_failure(function, status) raises. Returns 0 when that was the
 * ended type (noted; the step goes on), -1 with the exception set otherwise. */
typedef struct { bool event, terminate, early; double last; } Step3; /* fmi3DoStep's outputs */

static int failed_with(Loop *L, Py_ssize_t index, const char *function, int status, const Step3 *out) {
    Slot *s = &L->slots[index];
    PyObject *r, *type, *value, *tb, *time;
    if (PyErr_CheckSignals() < 0) return -1; /* a Ctrl-C the FMU re-armed: it wins over its Error */
    r = out ? PyObject_CallFunction(s->on_failure, "siiiid", function, status, (int)out->event, (int)out->terminate,
                                    (int)out->early, out->last)
            : PyObject_CallFunction(s->on_failure, "si", function, status);
    if (r) {
        Py_DECREF(r);
        PyErr_SetString(PyExc_RuntimeError, "on_failure returned instead of raising");
        return -1;
    }
    if ((strcmp(function, "fmi2DoStep") != 0 && strcmp(function, "fmi3DoStep") != 0)
        || !PyErr_ExceptionMatches(L->ended_type))
        return -1;
    PyErr_Fetch(&type, &value, &tb);
    PyErr_NormalizeException(&type, &value, &tb);
    time = value ? PyObject_GetAttrString(value, "time") : NULL;
    Py_XDECREF(type);
    Py_XDECREF(value);
    Py_XDECREF(tb);
    if (!time) return -1;
    L->ended_slot[L->n_ended] = index;
    L->ended_has_time[L->n_ended] = time != Py_None;
    L->ended_time[L->n_ended] = time != Py_None ? PyFloat_AsDouble(time) : 0.0;
    Py_DECREF(time);
    if (PyErr_Occurred()) return -1;
    L->n_ended++;
    return 0;
}

static int failed(Loop *L, Py_ssize_t index, const char *function, int status) {
    return failed_with(L, index, function, status, NULL);
}

static inline int call_plan(Slot *s, Plan *p) {
    if (p->kind == REAL) return ((RealFn)p->fn)(s->instance, p->vr, (size_t)p->n, p->dbuf);
    if (p->kind <= BOOLEAN) return ((IntFn)p->fn)(s->instance, p->vr, (size_t)p->n, p->ibuf);
    return ((Values3Fn)p->fn)(s->instance, p->vr, (size_t)p->n, p->raw, (size_t)p->n);
}

static inline int call_values(Slot *s, Plan *p) {
    int status;
    if (s->release_gil) {
        Py_BEGIN_ALLOW_THREADS
        status = call_plan(s, p);
        Py_END_ALLOW_THREADS
    } else {
        status = call_plan(s, p);
    }
    return status;
}

/* an FMI 3.0 plan's values from doubles (exact: every value crossed as one) and back */
static void pack3(Plan *p, const double *from) {
    for (Py_ssize_t j = 0; j < p->n; j++) {
        double v = from[p->pos[j]];
        switch (p->kind) {
        case F3_FLOAT64: ((double *)p->raw)[j] = v; break;
        case F3_FLOAT32: ((float *)p->raw)[j] = (float)v; break;
        case F3_INT8: ((int8_t *)p->raw)[j] = (int8_t)v; break;
        case F3_UINT8: ((uint8_t *)p->raw)[j] = (uint8_t)v; break;
        case F3_INT16: ((int16_t *)p->raw)[j] = (int16_t)v; break;
        case F3_UINT16: ((uint16_t *)p->raw)[j] = (uint16_t)v; break;
        case F3_INT32: ((int32_t *)p->raw)[j] = (int32_t)v; break;
        case F3_UINT32: ((uint32_t *)p->raw)[j] = (uint32_t)v; break;
        default: ((bool *)p->raw)[j] = v != 0.0; break;
        }
    }
}

static void unpack3(const Plan *p, double *dest) {
    for (Py_ssize_t j = 0; j < p->n; j++) {
        double v;
        switch (p->kind) {
        case F3_FLOAT64: v = ((double *)p->raw)[j]; break;
        case F3_FLOAT32: v = ((float *)p->raw)[j]; break;
        case F3_INT8: v = ((int8_t *)p->raw)[j]; break;
        case F3_UINT8: v = ((uint8_t *)p->raw)[j]; break;
        case F3_INT16: v = ((int16_t *)p->raw)[j]; break;
        case F3_UINT16: v = ((uint16_t *)p->raw)[j]; break;
        case F3_INT32: v = ((int32_t *)p->raw)[j]; break;
        case F3_UINT32: v = ((uint32_t *)p->raw)[j]; break;
        default: v = ((bool *)p->raw)[j] ? 1.0 : 0.0; break;
        }
        dest[p->pos[j]] = v;
    }
}

/* fmi2Set<Type> of the slot's inputs (in_values), one call per type */
static int set_inputs(Loop *L, Py_ssize_t index) {
    Slot *s = &L->slots[index];
    int64_t t0 = L->timing ? now_ns() : 0;
    for (Py_ssize_t k = 0; k < s->n_sets; k++) {
        Plan *p = &s->sets[k];
        if (p->kind == REAL)
            for (Py_ssize_t j = 0; j < p->n; j++) p->dbuf[j] = s->in_values[p->pos[j]];
        else if (p->kind <= BOOLEAN)
            for (Py_ssize_t j = 0; j < p->n; j++) p->ibuf[j] = (int)s->in_values[p->pos[j]];
        else
            pack3(p, s->in_values);
        int status = call_values(s, p);
        if (status > L->worst_success) {
            failed(L, index, p->name, status); /* only fmi2DoStep's status can end the run */
            return -1;
        }
    }
    if (L->timing) {
        s->ns_set += now_ns() - t0;
        L->timed_calls++;
    }
    return 0;
}

/* fmi2Get<Type> of the plans' outputs into dest (positions in the slot's outputs) */
static int get_outputs(Loop *L, Py_ssize_t index, Plan *plans, Py_ssize_t n_plans, double *dest) {
    Slot *s = &L->slots[index];
    int64_t t0 = L->timing ? now_ns() : 0;
    for (Py_ssize_t k = 0; k < n_plans; k++) {
        Plan *p = &plans[k];
        int status = call_values(s, p);
        if (status > L->worst_success) {
            failed(L, index, p->name, status); /* only fmi2DoStep's status can end the run */
            return -1;
        }
        if (p->kind == REAL)
            for (Py_ssize_t j = 0; j < p->n; j++) dest[p->pos[j]] = p->dbuf[j];
        else if (p->kind == INTEGER)
            for (Py_ssize_t j = 0; j < p->n; j++) dest[p->pos[j]] = (double)p->ibuf[j];
        else if (p->kind == BOOLEAN)
            for (Py_ssize_t j = 0; j < p->n; j++) dest[p->pos[j]] = p->ibuf[j] != 0 ? 1.0 : 0.0;
        else
            unpack3(p, dest);
    }
    if (L->timing) {
        s->ns_get += now_ns() - t0;
        L->timed_calls++;
    }
    return 0;
}

static int do_step3(Loop *L, Py_ssize_t index, double t, double h) {
    Slot *s = &L->slots[index];
    int status;
    Step3 out = {false, false, false, NAN};
    int64_t t0 = L->timing ? now_ns() : 0;
    if (s->release_gil) {
        Py_BEGIN_ALLOW_THREADS
        status = s->do_step3(s->instance, t, h, true, &out.event, &out.terminate, &out.early, &out.last);
        Py_END_ALLOW_THREADS
    } else {
        status = s->do_step3(s->instance, t, h, true, &out.event, &out.terminate, &out.early, &out.last);
    }
    if (L->timing) {
        s->ns_step += now_ns() - t0;
        s->calls++;
        L->timed_calls++;
    }
    if (status > L->worst_success || out.event || out.terminate || out.early)
        return failed_with(L, index, "fmi3DoStep", status, &out);
    return 0;
}

static int do_step(Loop *L, Py_ssize_t index, double t, double h) {
    Slot *s = &L->slots[index];
    int status;
    if (s->do_step3) return do_step3(L, index, t, h);
    int64_t t0 = L->timing ? now_ns() : 0;
    if (s->release_gil) {
        Py_BEGIN_ALLOW_THREADS
        status = s->do_step(s->instance, t, h, 1); /* noSetFMUStatePriorToCurrentPoint */
        Py_END_ALLOW_THREADS
    } else {
        status = s->do_step(s->instance, t, h, 1);
    }
    if (L->timing) {
        s->ns_step += now_ns() - t0;
        s->calls++;
        L->timed_calls++;
    }
    if (status > L->worst_success) return failed(L, index, "fmi2DoStep", status);
    return 0;
}

/* -- the algorithms (algorithms.py's _run_jacobi and _run_gauss_seidel, one base step) -------- */

static int jacobi_step(Loop *L, double t, double t_next) {
    int64_t n = L->n;
    for (Py_ssize_t i = 0; i < L->n_slots; i++) {
        Slot *s = &L->slots[i];
        if (s->n_in && (s->factor == 1 || n % s->factor == 0)) {
            L->current = i;
            if (set_inputs(L, i) < 0) return -1;
        }
    }
    for (Py_ssize_t i = 0; i < L->n_slots; i++) {
        Slot *s = &L->slots[i];
        if (s->factor != 1 && n % s->factor) continue;
        double h = s->factor == 1 ? t_next - t : ns_to_s(L->start_ns + (n + s->factor) * L->step_ns) - t;
        L->current = i;
        if (do_step(L, i, t, h) < 0) return -1;
    }
    n = ++L->n;
    for (Py_ssize_t i = 0; i < L->n_slots; i++) {
        Slot *s = &L->slots[i];
        if (s->factor == 1 || n % s->factor == 0) {
            L->current = i;
            if (get_outputs(L, i, s->gets, s->n_gets, s->outputs) < 0) return -1;
        }
    }
    for (Py_ssize_t k = 0; k < L->n_transfers; k++) {
        Transfer *x = &L->transfers[k];
        if (x->k == 1 || n % x->k == 0) L->slots[x->dst].in_values[x->pin] = L->slots[x->src].outputs[x->pos];
    }
    return 0;
}

static int gauss_seidel_step(Loop *L, double t, double t_next) {
    int64_t n = L->n;
    double h1 = t_next - t;
    for (Py_ssize_t o = 0; o < L->n_order; o++) {
        Py_ssize_t i = L->order[o];
        Slot *s = &L->slots[i];
        double h;
        if (s->factor == 1) h = h1;
        else if (n % s->factor) continue;
        else h = ns_to_s(L->start_ns + (n + s->factor) * L->step_ns) - t;
        L->current = i;
        if (s->n_in) {
            for (Py_ssize_t k = 0; k < s->n_in; k++) s->in_values[k] = L->slots[s->src_slot[k]].outputs[s->src_pos[k]];
            if (set_inputs(L, i) < 0) return -1;
            /* y(t_n) of direct feedthrough, for those after it */
            if (s->n_throughs && get_outputs(L, i, s->throughs, s->n_throughs, s->outputs) < 0) return -1;
        }
        if (do_step(L, i, t, h) < 0) return -1;
        if (s->all_held) {
            if (get_outputs(L, i, s->gets, s->n_gets, s->outputs) < 0) return -1;
        } else {
            if (get_outputs(L, i, s->gets, s->n_gets, s->pending) < 0) return -1;
            s->has_pending = 1;
            if (s->any_held)
                for (Py_ssize_t k = 0; k < s->n_out; k++)
                    if (s->held[k]) s->outputs[k] = s->pending[k];
        }
    }
    n = ++L->n;
    for (Py_ssize_t i = 0; i < L->n_slots; i++) {
        Slot *s = &L->slots[i];
        if (!s->all_held && s->has_pending && (s->factor == 1 || n % s->factor == 0)) {
            memcpy(s->outputs, s->pending, (size_t)s->n_out * sizeof(double));
            s->has_pending = 0;
        }
    }
    return 0;
}

/* -- Loop.run ---------------------------------------------------------------------------------- */

static PyObject *Loop_run(Loop *L, PyObject *args) {
    PyObject *target;
    Py_ssize_t max_steps, width = 1 + L->n_rec, capacity, steps = 0;
    Py_buffer view;
    if (!PyArg_ParseTuple(args, "On:run", &target, &max_steps)) return NULL;
    if (PyObject_GetBuffer(target, &view, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE | PyBUF_FORMAT) < 0) return NULL;
    if (view.ndim != 2 || view.itemsize != 8 || !view.format || strcmp(view.format, "d") != 0
        || view.shape[1] != width || view.shape[0] < 1) {
        PyBuffer_Release(&view);
        return PyErr_Format(PyExc_ValueError, "run: expected a C-contiguous float64 array of shape (k >= 1, %zd)", width);
    }
    capacity = view.shape[0];
    double *rows = (double *)view.buf;
    L->rows = 0;
    L->n_ended = 0;
    while (L->state == RUNNING && L->rows < capacity && steps < max_steps) {
        Segment *g = &L->segments[L->seg];
        if (L->i >= g->m) { /* the next segment */
            if (++L->seg >= L->n_segments) {
                L->state = DONE;
                break;
            }
            L->i = 0;
            continue;
        }
        if (PyErr_CheckSignals() < 0) goto error;
        if ((L->n & 63) == 0) { /* let other threads have the GIL, however long the loop */
            Py_BEGIN_ALLOW_THREADS
            Py_END_ALLOW_THREADS
        }
        double t = L->t, t_next = ns_to_s(g->t0 + (L->i + 1) * g->dt);
        L->step = L->n;
        int r = L->algorithm == JACOBI ? jacobi_step(L, t, t_next) : gauss_seidel_step(L, t, t_next);
        if (r < 0) goto error;
        steps++;
        if (L->n_ended) {
            L->t_end_step = t_next;
            L->state = ENDED;
            break;
        }
        L->t = t_next;
        if ((g->offset + L->i) % g->modulus == 0 || L->n == L->last) {
            double *row = rows + L->rows * width;
            row[0] = t_next;
            for (Py_ssize_t j = 0; j < L->n_rec; j++) row[1 + j] = L->slots[L->rec_slot[j]].outputs[L->rec_pos[j]];
            L->rows++;
        }
        L->i++;
    }
    /* a step ending exactly at the end of the last segment: done without another call */
    if (L->state == RUNNING && L->seg == L->n_segments - 1 && L->i >= L->segments[L->seg].m) L->state = DONE;
    PyBuffer_Release(&view);
    return PyLong_FromSsize_t(L->rows);
error:
    PyBuffer_Release(&view);
    return NULL;
}

static PyObject *value_of(int kind, double v) {
    kind = value_class(kind);
    if (kind == INTEGER) return PyLong_FromDouble(v);
    if (kind == BOOLEAN) return PyBool_FromLong(v != 0.0);
    return PyFloat_FromDouble(v);
}

static PyObject *Loop_outputs(Loop *L, PyObject *arg) {
    Py_ssize_t i = PyLong_AsSsize_t(arg);
    if (i == -1 && PyErr_Occurred()) return NULL;
    if (i < 0 || i >= L->n_slots) return PyErr_Format(PyExc_IndexError, "slot %zd of %zd", i, L->n_slots);
    Slot *s = &L->slots[i];
    PyObject *list = PyList_New(s->n_out);
    if (!list) return NULL;
    for (Py_ssize_t k = 0; k < s->n_out; k++) {
        PyObject *v = value_of(s->out_kind[k], s->outputs[k]);
        if (!v) {
            Py_DECREF(list);
            return NULL;
        }
        PyList_SET_ITEM(list, k, v);
    }
    return list;
}

static PyObject *Loop_timing(Loop *L, PyObject *Py_UNUSED(ignored)) {
    /* ([(set s, doStep s, get s, doStep calls) per slot], timed calls) */
    PyObject *list = PyList_New(L->n_slots);
    if (!list) return NULL;
    for (Py_ssize_t i = 0; i < L->n_slots; i++) {
        Slot *s = &L->slots[i];
        PyObject *item = Py_BuildValue("(dddL)", s->ns_set / 1e9, s->ns_step / 1e9, s->ns_get / 1e9, (long long)s->calls);
        if (!item) {
            Py_DECREF(list);
            return NULL;
        }
        PyList_SET_ITEM(list, i, item);
    }
    return Py_BuildValue("(NL)", list, (long long)L->timed_calls);
}

static PyObject *Loop_get_ended(Loop *L, void *Py_UNUSED(closure)) {
    PyObject *list = PyList_New(L->n_ended);
    if (!list) return NULL;
    for (Py_ssize_t k = 0; k < L->n_ended; k++) {
        PyObject *item = L->ended_has_time[k] ? Py_BuildValue("(nd)", L->ended_slot[k], L->ended_time[k])
                                              : Py_BuildValue("(nO)", L->ended_slot[k], Py_None);
        if (!item) {
            Py_DECREF(list);
            return NULL;
        }
        PyList_SET_ITEM(list, k, item);
    }
    return list;
}

static PyObject *Loop_get_n(Loop *L, void *c) { (void)c; return PyLong_FromLongLong(L->n); }
static PyObject *Loop_get_step(Loop *L, void *c) { (void)c; return PyLong_FromLongLong(L->step); }
static PyObject *Loop_get_current(Loop *L, void *c) { (void)c; return PyLong_FromSsize_t(L->current); }
static PyObject *Loop_get_rows(Loop *L, void *c) { (void)c; return PyLong_FromSsize_t(L->rows); }
static PyObject *Loop_get_state(Loop *L, void *c) { (void)c; return PyLong_FromLong(L->state); }
static PyObject *Loop_get_t(Loop *L, void *c) { (void)c; return PyFloat_FromDouble(L->t); }
static PyObject *Loop_get_t_next(Loop *L, void *c) { (void)c; return PyFloat_FromDouble(L->t_end_step); }

/* -- construction ------------------------------------------------------------------------------ */

static void free_plans(Plan *plans, Py_ssize_t n) {
    if (!plans) return;
    for (Py_ssize_t k = 0; k < n; k++) {
        free(plans[k].vr);
        free(plans[k].pos);
        free(plans[k].dbuf);
        free(plans[k].ibuf);
        free(plans[k].raw);
    }
    free(plans);
}

static void Loop_dealloc(Loop *L) {
    if (L->slots) {
        for (Py_ssize_t i = 0; i < L->n_slots; i++) {
            Slot *s = &L->slots[i];
            free_plans(s->sets, s->n_sets);
            free_plans(s->gets, s->n_gets);
            free_plans(s->throughs, s->n_throughs);
            free(s->in_values);
            free(s->src_slot);
            free(s->src_pos);
            free(s->outputs);
            free(s->pending);
            free(s->held);
            free(s->out_kind);
            Py_XDECREF(s->on_failure);
        }
        free(L->slots);
    }
    free(L->order);
    free(L->transfers);
    free(L->segments);
    free(L->rec_slot);
    free(L->rec_pos);
    free(L->ended_slot);
    free(L->ended_time);
    free(L->ended_has_time);
    Py_XDECREF(L->ended_type);
    Py_TYPE(L)->tp_free((PyObject *)L);
}

static void *zalloc(Py_ssize_t n, size_t size) { /* at least one element, zeroed */
    void *p = calloc((size_t)(n > 0 ? n : 1), size);
    if (!p) PyErr_NoMemory();
    return p;
}

static PyObject *item_seq(PyObject *seq, Py_ssize_t i, const char *what) { /* borrowed -> new fast sequence */
    return PySequence_Fast(PySequence_Fast_GET_ITEM(seq, i), what);
}

static int as_ssize(PyObject *o, Py_ssize_t *out, Py_ssize_t lo, Py_ssize_t hi, const char *what) {
    Py_ssize_t v = PyLong_AsSsize_t(o);
    if (v == -1 && PyErr_Occurred()) return -1;
    if (v < lo || v >= hi) {
        PyErr_Format(PyExc_ValueError, "%s = %zd: expected %zd <= value < %zd", what, v, lo, hi);
        return -1;
    }
    *out = v;
    return 0;
}

/* plans: [(kind, function address, name, [value references], [positions]), ...] */
static int read_plans(PyObject *spec, Plan **out, Py_ssize_t *n_out, Py_ssize_t limit) {
    PyObject *seq = PySequence_Fast(spec, "plans must be a sequence");
    if (!seq) return -1;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    Plan *plans = zalloc(n, sizeof(Plan));
    if (!plans) goto fail;
    *out = plans;
    *n_out = 0;
    for (Py_ssize_t k = 0; k < n; k++) {
        int kind;
        PyObject *fn, *vrs, *pos, *name;
        Plan *p = &plans[k];
        if (!PyArg_ParseTuple(PySequence_Fast_GET_ITEM(seq, k), "iOUOO", &kind, &fn, &name, &vrs, &pos)) goto fail;
        (*n_out)++;
        if (kind < REAL || kind > LAST_KIND) {
            PyErr_Format(PyExc_ValueError, "plan kind %d: expected REAL, INTEGER, BOOLEAN or an FMI 3.0 kind", kind);
            goto fail;
        }
        p->kind = kind;
        p->fn = PyLong_AsVoidPtr(fn);
        if (!p->fn) {
            if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "a function address is NULL");
            goto fail;
        }
        const char *text = PyUnicode_AsUTF8(name);
        if (!text) goto fail;
        if (strlen(text) >= sizeof p->name) {
            PyErr_SetString(PyExc_ValueError, "a function name is too long");
            goto fail;
        }
        strcpy(p->name, text);
        PyObject *v = PySequence_Fast(vrs, "value references"), *q = PySequence_Fast(pos, "positions");
        if (!v || !q) {
            Py_XDECREF(v);
            Py_XDECREF(q);
            goto fail;
        }
        p->n = PySequence_Fast_GET_SIZE(v);
        if (PySequence_Fast_GET_SIZE(q) != p->n) {
            Py_DECREF(v);
            Py_DECREF(q);
            PyErr_SetString(PyExc_ValueError, "as many positions as value references expected");
            goto fail;
        }
        p->vr = zalloc(p->n, sizeof(unsigned int));
        p->pos = zalloc(p->n, sizeof(Py_ssize_t));
        p->dbuf = zalloc(p->n, sizeof(double));
        p->ibuf = zalloc(p->n, sizeof(int));
        p->raw = zalloc(p->n, 8);
        int bad = !p->vr || !p->pos || !p->dbuf || !p->ibuf || !p->raw;
        for (Py_ssize_t j = 0; !bad && j < p->n; j++) {
            unsigned long vr = PyLong_AsUnsignedLong(PySequence_Fast_GET_ITEM(v, j));
            if (PyErr_Occurred() || vr > 0xFFFFFFFFul) {
                if (!PyErr_Occurred()) PyErr_SetString(PyExc_OverflowError, "value reference out of range");
                bad = 1;
                break;
            }
            p->vr[j] = (unsigned int)vr;
            bad = as_ssize(PySequence_Fast_GET_ITEM(q, j), &p->pos[j], 0, limit, "position") < 0;
        }
        Py_DECREF(v);
        Py_DECREF(q);
        if (bad) goto fail;
    }
    Py_DECREF(seq);
    return 0;
fail:
    Py_DECREF(seq);
    return -1;
}

/* slot: (instance, do_step address, release_gil, factor, sets, gets, throughs, n_in,
 *        in_sources [(slot, position)], held [bool per output], out_kind [kind per output],
 *        outputs [values], in_values [values], on_failure[, FMI version: 2, the default, or 3]) */
static int read_slot(Loop *L, Py_ssize_t index, PyObject *spec) {
    Slot *s = &L->slots[index];
    PyObject *instance, *fn, *sets, *gets, *throughs, *sources, *held, *kinds, *outputs, *in_values, *on_failure;
    int release_gil;
    long long factor;
    Py_ssize_t n_in;
    int version = 2;
    if (!PyArg_ParseTuple(spec, "OOpLOOOnOOOOOO|i:slot", &instance, &fn, &release_gil, &factor, &sets, &gets,
                          &throughs, &n_in, &sources, &held, &kinds, &outputs, &in_values, &on_failure, &version))
        return -1;
    if (version != 2 && version != 3) {
        PyErr_Format(PyExc_ValueError, "FMI version %d: expected 2 or 3", version);
        return -1;
    }
    s->instance = PyLong_AsVoidPtr(instance);
    void *step = PyLong_AsVoidPtr(fn);
    if (PyErr_Occurred()) return -1;
    if (!step) {
        PyErr_SetString(PyExc_ValueError, "the DoStep address is NULL");
        return -1;
    }
    if (version == 3) s->do_step3 = (DoStep3Fn)step;
    else s->do_step = (DoStepFn)step;
    if (factor < 1) {
        PyErr_SetString(PyExc_ValueError, "a decimation factor must be >= 1");
        return -1;
    }
    if (!PyCallable_Check(on_failure)) {
        PyErr_SetString(PyExc_TypeError, "on_failure must be callable");
        return -1;
    }
    s->on_failure = Py_NewRef(on_failure);
    s->release_gil = release_gil;
    s->factor = factor;
    s->n_in = n_in;
    PyObject *h = PySequence_Fast(held, "held"), *k = PySequence_Fast(kinds, "kinds"),
             *o = PySequence_Fast(outputs, "outputs"), *iv = PySequence_Fast(in_values, "in_values"),
             *src = PySequence_Fast(sources, "in_sources");
    int ok = h && k && o && iv && src;
    if (ok) {
        s->n_out = PySequence_Fast_GET_SIZE(o);
        ok = PySequence_Fast_GET_SIZE(h) == s->n_out && PySequence_Fast_GET_SIZE(k) == s->n_out
             && PySequence_Fast_GET_SIZE(iv) == n_in && PySequence_Fast_GET_SIZE(src) == n_in;
        if (!ok) PyErr_SetString(PyExc_ValueError, "a slot's held, kinds, outputs, in_values or in_sources has the wrong length");
    }
    if (ok) {
        s->outputs = zalloc(s->n_out, sizeof(double));
        s->pending = zalloc(s->n_out, sizeof(double));
        s->held = zalloc(s->n_out, 1);
        s->out_kind = zalloc(s->n_out, sizeof(int));
        s->in_values = zalloc(n_in, sizeof(double));
        s->src_slot = zalloc(n_in, sizeof(Py_ssize_t));
        s->src_pos = zalloc(n_in, sizeof(Py_ssize_t));
        ok = s->outputs && s->pending && s->held && s->out_kind && s->in_values && s->src_slot && s->src_pos;
    }
    s->all_held = 1;
    for (Py_ssize_t j = 0; ok && j < s->n_out; j++) {
        int t = PyObject_IsTrue(PySequence_Fast_GET_ITEM(h, j));
        long kind = PyLong_AsLong(PySequence_Fast_GET_ITEM(k, j));
        double v = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(o, j));
        if (t < 0 || PyErr_Occurred()) ok = 0;
        else if (kind < REAL || kind > LAST_KIND) {
            PyErr_SetString(PyExc_ValueError, "an output kind must be REAL, INTEGER, BOOLEAN or an FMI 3.0 kind");
            ok = 0;
        } else {
            s->held[j] = (char)t;
            s->all_held &= t;
            s->any_held |= t;
            s->out_kind[j] = (int)kind;
            s->outputs[j] = value_class((int)kind) == BOOLEAN ? (v != 0.0 ? 1.0 : 0.0) : v;
        }
    }
    for (Py_ssize_t j = 0; ok && j < n_in; j++) {
        PyObject *pair = PySequence_Fast_GET_ITEM(src, j), *none = PySequence_Fast_GET_ITEM(iv, j);
        Py_ssize_t a, b;
        if (!PyArg_ParseTuple(pair, "nn", &a, &b)) ok = 0;
        else if (a < 0 || a >= L->n_slots) {
            PyErr_SetString(PyExc_ValueError, "an input's source slot is out of range");
            ok = 0;
        } else {
            s->src_slot[j] = a;
            s->src_pos[j] = b;
            s->in_values[j] = none == Py_None ? 0.0 : PyFloat_AsDouble(none);
            if (PyErr_Occurred()) ok = 0;
        }
    }
    Py_XDECREF(h);
    Py_XDECREF(k);
    Py_XDECREF(o);
    Py_XDECREF(iv);
    Py_XDECREF(src);
    if (!ok) return -1;
    if (read_plans(sets, &s->sets, &s->n_sets, n_in) < 0) return -1;
    if (read_plans(gets, &s->gets, &s->n_gets, s->n_out) < 0) return -1;
    if (read_plans(throughs, &s->throughs, &s->n_throughs, s->n_out) < 0) return -1;
    return 0;
}

static PyObject *Loop_new(PyTypeObject *type, PyObject *args, PyObject *kwargs) {
    int algorithm, timing, worst_success;
    PyObject *slots, *order, *transfers, *segments, *recorded, *ended_type;
    long long start_ns, step_ns, last;
    Loop *L;
    if (kwargs && PyDict_GET_SIZE(kwargs)) {
        PyErr_SetString(PyExc_TypeError, "Loop takes no keyword arguments");
        return NULL;
    }
    if (!PyArg_ParseTuple(args, "iOOOOLLLOpiO:Loop", &algorithm, &slots, &order, &transfers, &segments, &start_ns,
                          &step_ns, &last, &recorded, &timing, &worst_success, &ended_type))
        return NULL;
    if (algorithm != JACOBI && algorithm != GAUSS_SEIDEL) {
        PyErr_Format(PyExc_ValueError, "algorithm %d: expected JACOBI or GAUSS_SEIDEL", algorithm);
        return NULL;
    }
    if (!PyType_Check(ended_type) || !PyType_IsSubtype((PyTypeObject *)ended_type, (PyTypeObject *)PyExc_BaseException)) {
        PyErr_SetString(PyExc_TypeError, "ended_type must be an exception type");
        return NULL;
    }
    if (!(L = (Loop *)type->tp_alloc(type, 0))) return NULL;
    L->algorithm = algorithm;
    L->timing = timing;
    L->worst_success = worst_success;
    L->start_ns = start_ns;
    L->step_ns = step_ns;
    L->last = last;
    L->ended_type = Py_NewRef(ended_type);
    PyObject *seq = NULL;

    if (!(seq = PySequence_Fast(slots, "slots must be a sequence"))) goto error;
    L->n_slots = PySequence_Fast_GET_SIZE(seq);
    if (!(L->slots = zalloc(L->n_slots, sizeof(Slot)))) goto error;
    if (!(L->ended_slot = zalloc(L->n_slots, sizeof(Py_ssize_t))) || !(L->ended_time = zalloc(L->n_slots, sizeof(double)))
        || !(L->ended_has_time = zalloc(L->n_slots, 1)))
        goto error;
    for (Py_ssize_t i = 0; i < L->n_slots; i++)
        if (read_slot(L, i, PySequence_Fast_GET_ITEM(seq, i)) < 0) goto error;
    for (Py_ssize_t i = 0; i < L->n_slots; i++) { /* the sources' positions, now that every slot is read */
        Slot *s = &L->slots[i];
        for (Py_ssize_t j = 0; j < s->n_in; j++)
            if (s->src_pos[j] < 0 || s->src_pos[j] >= L->slots[s->src_slot[j]].n_out) {
                PyErr_SetString(PyExc_ValueError, "an input's source position is out of range");
                goto error;
            }
    }
    Py_CLEAR(seq);

    if (!(seq = PySequence_Fast(order, "order must be a sequence"))) goto error;
    L->n_order = PySequence_Fast_GET_SIZE(seq);
    if (!(L->order = zalloc(L->n_order, sizeof(Py_ssize_t)))) goto error;
    for (Py_ssize_t i = 0; i < L->n_order; i++)
        if (as_ssize(PySequence_Fast_GET_ITEM(seq, i), &L->order[i], 0, L->n_slots, "order") < 0) goto error;
    Py_CLEAR(seq);

    if (!(seq = PySequence_Fast(transfers, "transfers must be a sequence"))) goto error;
    L->n_transfers = PySequence_Fast_GET_SIZE(seq);
    if (!(L->transfers = zalloc(L->n_transfers, sizeof(Transfer)))) goto error;
    for (Py_ssize_t i = 0; i < L->n_transfers; i++) {
        Transfer *x = &L->transfers[i];
        long long k;
        if (!PyArg_ParseTuple(PySequence_Fast_GET_ITEM(seq, i), "Lnnnn", &k, &x->dst, &x->pin, &x->src, &x->pos)) goto error;
        x->k = k;
        if (k < 1 || x->dst < 0 || x->dst >= L->n_slots || x->src < 0 || x->src >= L->n_slots
            || x->pin < 0 || x->pin >= L->slots[x->dst].n_in || x->pos < 0 || x->pos >= L->slots[x->src].n_out) {
            PyErr_SetString(PyExc_ValueError, "a transfer is out of range");
            goto error;
        }
    }
    Py_CLEAR(seq);

    if (!(seq = PySequence_Fast(segments, "segments must be a sequence"))) goto error;
    L->n_segments = PySequence_Fast_GET_SIZE(seq);
    if (L->n_segments < 1) {
        PyErr_SetString(PyExc_ValueError, "at least one segment expected");
        goto error;
    }
    if (!(L->segments = zalloc(L->n_segments, sizeof(Segment)))) goto error;
    for (Py_ssize_t i = 0; i < L->n_segments; i++) {
        Segment *g = &L->segments[i];
        long long t0, dt, m, offset, modulus;
        if (!PyArg_ParseTuple(PySequence_Fast_GET_ITEM(seq, i), "LLLLL", &t0, &dt, &m, &offset, &modulus)) goto error;
        if (m < 0 || modulus < 1) {
            PyErr_SetString(PyExc_ValueError, "a segment needs m >= 0 and modulus >= 1");
            goto error;
        }
        *g = (Segment){t0, dt, m, offset, modulus};
    }
    Py_CLEAR(seq);

    if (!(seq = PySequence_Fast(recorded, "recorded must be a sequence"))) goto error;
    L->n_rec = PySequence_Fast_GET_SIZE(seq);
    if (!(L->rec_slot = zalloc(L->n_rec, sizeof(Py_ssize_t))) || !(L->rec_pos = zalloc(L->n_rec, sizeof(Py_ssize_t))))
        goto error;
    for (Py_ssize_t j = 0; j < L->n_rec; j++) {
        if (!PyArg_ParseTuple(PySequence_Fast_GET_ITEM(seq, j), "nn", &L->rec_slot[j], &L->rec_pos[j])) goto error;
        if (L->rec_slot[j] < 0 || L->rec_slot[j] >= L->n_slots || L->rec_pos[j] < 0
            || L->rec_pos[j] >= L->slots[L->rec_slot[j]].n_out) {
            PyErr_SetString(PyExc_ValueError, "a recorded output is out of range");
            goto error;
        }
    }
    Py_CLEAR(seq);
    L->t = ns_to_s(L->segments[0].t0);
    L->current = L->n_slots ? 0 : -1;
    return (PyObject *)L;
error:
    Py_XDECREF(seq);
    Py_DECREF(L);
    return NULL;
}

/* -- the FMUs' logger ---------------------------------------------------------------------------- */

static PyObject *log_dispatch; /* set_logger(dispatch); kept for the life of the process */

static void logger(void *env, const char *instance, int status, const char *category, const char *message, ...) {
    char small[1024], *text = small;
    int n = 0;
    if (message) {
        va_list ap;
        va_start(ap, message);
        n = vsnprintf(small, sizeof small, message, ap);
        va_end(ap);
        if (n >= (int)sizeof small && (text = malloc((size_t)n + 1)) != NULL) {
            va_start(ap, message);
            vsnprintf(text, (size_t)n + 1, message, ap);
            va_end(ap);
        } else if (n >= (int)sizeof small) {
            text = small; /* no memory for the whole message: its start */
        }
    }
    if (n < 0) text = (char *)message; /* a format vsnprintf refuses: the text as it is */
    PyGILState_STATE gil = PyGILState_Ensure();
    if (log_dispatch) {
        PyObject *r = PyObject_CallFunction(log_dispatch, "nyiyy", (Py_ssize_t)env, instance, status, category,
                                            message ? text : NULL);
        if (r) Py_DECREF(r);
        else PyErr_WriteUnraisable(log_dispatch);
    }
    PyGILState_Release(gil);
    if (text != small && text != message) free(text);
}

static PyObject *py_set_logger(PyObject *self, PyObject *dispatch) {
    (void)self;
    if (!PyCallable_Check(dispatch)) {
        PyErr_SetString(PyExc_TypeError, "set_logger: dispatch must be callable");
        return NULL;
    }
    Py_XSETREF(log_dispatch, Py_NewRef(dispatch));
    Py_RETURN_NONE;
}

static PyObject *py_logger_address(PyObject *self, PyObject *Py_UNUSED(ignored)) {
    (void)self;
    return PyLong_FromVoidPtr((void *)logger);
}

static PyObject *py_ns_to_s(PyObject *self, PyObject *arg) {
    (void)self;
    long long ns = PyLong_AsLongLong(arg);
    if (ns == -1 && PyErr_Occurred()) return NULL;
    return PyFloat_FromDouble(ns_to_s(ns));
}

static PyObject *py_clock_cost(PyObject *self, PyObject *Py_UNUSED(ignored)) {
    /* s a timed call costs beyond the call: two clock reads and the sums, median of 5 loops */
    (void)self;
    double costs[5];
    volatile int64_t sink = 0;
    for (int r = 0; r < 5; r++) {
        int64_t a = now_ns();
        for (int i = 0; i < 4000; i++) {
            int64_t t0 = now_ns();
            sink += now_ns() - t0;
        }
        costs[r] = (double)(now_ns() - a) / 4000 / 1e9;
    }
    for (int i = 1; i < 5; i++)
        for (int j = i; j > 0 && costs[j] < costs[j - 1]; j--) {
            double x = costs[j];
            costs[j] = costs[j - 1];
            costs[j - 1] = x;
        }
    (void)sink;
    return PyFloat_FromDouble(costs[2]);
}

static PyMethodDef Loop_methods[] = {
    {"run", (PyCFunction)Loop_run, METH_VARARGS, "run(buffer, max_steps) -> rows written (see steploop.c)"},
    {"outputs", (PyCFunction)Loop_outputs, METH_O, "outputs(slot) -> the slot's current outputs"},
    {"timing", (PyCFunction)Loop_timing, METH_NOARGS, "([(set s, doStep s, get s, calls)], timed calls)"},
    {NULL, NULL, 0, NULL},
};

static PyGetSetDef Loop_getset[] = {
    {"n", (getter)Loop_get_n, NULL, "base steps taken", NULL},
    {"step", (getter)Loop_get_step, NULL, "the base step being taken, or the last one taken", NULL},
    {"current", (getter)Loop_get_current, NULL, "the slot being called", NULL},
    {"rows", (getter)Loop_get_rows, NULL, "rows written by the last run()", NULL},
    {"state", (getter)Loop_get_state, NULL, "RUNNING, DONE or ENDED", NULL},
    {"t", (getter)Loop_get_t, NULL, "the time reached (s)", NULL},
    {"t_next", (getter)Loop_get_t_next, NULL, "ENDED: the end of the step in which it ended (s)", NULL},
    {"ended", (getter)Loop_get_ended, NULL, "ENDED: [(slot, time or None)] in stepping order", NULL},
    {NULL, NULL, NULL, NULL, NULL},
};

static PyTypeObject LoopType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "orchestrator._steploop.Loop",
    .tp_doc = "The master's stepping loop over FMI 2.0 and 3.0 binaries (see steploop.c).",
    .tp_basicsize = sizeof(Loop),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = Loop_new,
    .tp_dealloc = (destructor)Loop_dealloc,
    .tp_methods = Loop_methods,
    .tp_getset = Loop_getset,
};

static PyMethodDef module_methods[] = {
    {"ns_to_s", py_ns_to_s, METH_O, "ns / 10**9 as Python's true division rounds it (for the tests)"},
    {"clock_cost", py_clock_cost, METH_NOARGS, "s a timed call costs beyond the call"},
    {"set_logger", py_set_logger, METH_O, "set_logger(dispatch): where the FMUs' formatted log messages go"},
    {"logger_address", py_logger_address, METH_NOARGS, "the address of the fmi2CallbackLogger (see steploop.c)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, .m_name = "_steploop", .m_doc = "The master's compiled stepping loop.", .m_size = -1,
    .m_methods = module_methods,
};

PyMODINIT_FUNC PyInit__steploop(void) {
    PyObject *m;
    if (PyType_Ready(&LoopType) < 0) return NULL;
    if (!(m = PyModule_Create(&module))) return NULL;
    if (PyModule_AddObjectRef(m, "Loop", (PyObject *)&LoopType) < 0 || PyModule_AddIntConstant(m, "REAL", REAL) < 0
        || PyModule_AddIntConstant(m, "INTEGER", INTEGER) < 0 || PyModule_AddIntConstant(m, "BOOLEAN", BOOLEAN) < 0
        || PyModule_AddIntConstant(m, "JACOBI", JACOBI) < 0 || PyModule_AddIntConstant(m, "GAUSS_SEIDEL", GAUSS_SEIDEL) < 0
        || PyModule_AddIntConstant(m, "RUNNING", RUNNING) < 0 || PyModule_AddIntConstant(m, "DONE", DONE) < 0
        || PyModule_AddIntConstant(m, "ENDED", ENDED) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
