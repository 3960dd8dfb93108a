/* fmicall.c -- the master's calls of the FMI functions it makes every step, without ctypes.
 *
 * A Python extension module (dmservo_orchestrator._fmicall, compiled on first use by
 * accel.py, cached; the master falls back to ctypes without it). It holds no FMI logic: an
 * object of type Call is one function pointer of an FMU's binary, bound to one instance and,
 * for the value accessors, to fixed value-reference and value arrays:
 *
 *     Call(DO_STEP, fn, instance, None, release_gil, worst_success, on_error)(t, h)   -> None
 *     Call(GET_REAL, fn, instance, vrs, release_gil, worst_success, on_error)()        -> [float, ...]
 *     Call(SET_REAL, fn, instance, vrs, release_gil, worst_success, on_error)(values)  -> None
 *     Call(GET_INTEGER, fn, instance, vrs, release_gil, worst_success, on_error)()     -> [int, ...]
 *     Call(GET_BOOLEAN, fn, instance, vrs, release_gil, worst_success, on_error)()     -> [bool, ...]
 *
 * fn and instance are addresses (ints); vrs a sequence of value references. A status above
 * worst_success calls on_error(status), which raises (its exception is passed on); values that
 * cannot be passed (not a sequence of numbers of the right length) call on_error(None): the
 * function was not called. Both the threshold and what a failure becomes are the adapter's
 * (fmu.py, its status boundary), so that this file holds no FMI status of its own. With
 * release_gil the call runs with the GIL released (an FMU that does not host Python).
 * Every call is a vectorcall: no argument tuple, no ctypes conversion, no Python frame.
 *
 * Build (accel.py):  gcc -O2 -shared -fPIC -I<python include> fmicall.c -o _fmicall<ext suffix>
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <stddef.h>
#include <stdlib.h>
#include <string.h>

enum { DO_STEP = 0, GET_REAL = 1, SET_REAL = 2, GET_INTEGER = 3, GET_BOOLEAN = 4 };

typedef int (*DoStepFn)(void *, double, double, int);
typedef int (*ValuesFn)(void *, const unsigned int *, size_t, double *);
/* fmi2GetInteger and fmi2GetBoolean: fmi2Integer and fmi2Boolean are both int in FMI 2.0 */
typedef int (*IntValuesFn)(void *, const unsigned int *, size_t, int *);

typedef struct {
    PyObject_HEAD
    vectorcallfunc vectorcall;
    int kind, release_gil, worst_success;
    void *fn, *instance;
    unsigned int *vr;
    double *buf;
    Py_ssize_t n;
    PyObject *on_error;
} Call;

static PyObject *report(Call *self, PyObject *status) { /* on_error(status) raises; never returns a value */
    PyObject *r = status ? PyObject_CallOneArg(self->on_error, status) : NULL;
    Py_XDECREF(status);
    if (r) { /* on_error returned instead of raising: that is a bug of the caller */
        Py_DECREF(r);
        PyErr_SetString(PyExc_RuntimeError, "on_error returned instead of raising");
    }
    return NULL;
}

static PyObject *fail(Call *self, int status) { return report(self, PyLong_FromLong(status)); }

static PyObject *refuse(Call *self) { return report(self, Py_NewRef(Py_None)); }

static int call_do_step(Call *self, double t, double h) {
    int status;
    if (self->release_gil) {
        Py_BEGIN_ALLOW_THREADS
        status = ((DoStepFn)self->fn)(self->instance, t, h, 1);
        Py_END_ALLOW_THREADS
    } else {
        status = ((DoStepFn)self->fn)(self->instance, t, h, 1);
    }
    return status;
}

static int call_values(Call *self) {
    int status;
    if (self->release_gil) {
        Py_BEGIN_ALLOW_THREADS
        status = ((ValuesFn)self->fn)(self->instance, self->vr, (size_t)self->n, self->buf);
        Py_END_ALLOW_THREADS
    } else {
        status = ((ValuesFn)self->fn)(self->instance, self->vr, (size_t)self->n, self->buf);
    }
    return status;
}

static int call_int_values(Call *self) { /* into buf, read as n ints (an int is no larger than a double) */
    int status;
    if (self->release_gil) {
        Py_BEGIN_ALLOW_THREADS
        status = ((IntValuesFn)self->fn)(self->instance, self->vr, (size_t)self->n, (int *)self->buf);
        Py_END_ALLOW_THREADS
    } else {
        status = ((IntValuesFn)self->fn)(self->instance, self->vr, (size_t)self->n, (int *)self->buf);
    }
    return status;
}

static PyObject *Call_vectorcall(PyObject *callable, PyObject *const *args, size_t nargsf, PyObject *kwnames) {
    Call *self = (Call *)callable;
    Py_ssize_t nargs = PyVectorcall_NARGS(nargsf), i;
    static const Py_ssize_t NARGS[] = {2, 0, 1, 0, 0};
    int status;
    if (kwnames && PyTuple_GET_SIZE(kwnames)) {
        PyErr_SetString(PyExc_TypeError, "Call takes no keyword arguments");
        return NULL;
    }
    if (nargs != NARGS[self->kind]) {
        PyErr_Format(PyExc_TypeError, "Call takes %zd arguments (%zd given)", NARGS[self->kind], nargs);
        return NULL;
    }
    switch (self->kind) {
    case DO_STEP: {
        double t = PyFloat_AsDouble(args[0]), h;
        if (t == -1.0 && PyErr_Occurred()) return NULL;
        h = PyFloat_AsDouble(args[1]);
        if (h == -1.0 && PyErr_Occurred()) return NULL;
        status = call_do_step(self, t, h);
        if (status > self->worst_success) return fail(self, status);
        Py_RETURN_NONE;
    }
    case GET_REAL: {
        PyObject *list;
        status = call_values(self);
        if (status > self->worst_success) return fail(self, status);
        if (!(list = PyList_New(self->n))) return NULL;
        for (i = 0; i < self->n; i++) {
            PyObject *f = PyFloat_FromDouble(self->buf[i]);
            if (!f) {
                Py_DECREF(list);
                return NULL;
            }
            PyList_SET_ITEM(list, i, f);
        }
        return list;
    }
    case GET_INTEGER:
    case GET_BOOLEAN: {
        PyObject *list;
        const int *values = (const int *)self->buf;
        status = call_int_values(self);
        if (status > self->worst_success) return fail(self, status);
        if (!(list = PyList_New(self->n))) return NULL;
        for (i = 0; i < self->n; i++) {
            PyObject *v = self->kind == GET_BOOLEAN ? PyBool_FromLong(values[i]) : PyLong_FromLong(values[i]);
            if (!v) {
                Py_DECREF(list);
                return NULL;
            }
            PyList_SET_ITEM(list, i, v);
        }
        return list;
    }
    default: { /* SET_REAL */
        PyObject *seq = PySequence_Fast(args[0], "the values must be a sequence");
        if (!seq) {
            PyErr_Clear();
            return refuse(self);
        }
        if (PySequence_Fast_GET_SIZE(seq) != self->n) {
            Py_DECREF(seq);
            return refuse(self);
        }
        for (i = 0; i < self->n; i++) {
            double v = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, i));
            if (v == -1.0 && PyErr_Occurred()) {
                PyErr_Clear();
                Py_DECREF(seq);
                return refuse(self);
            }
            self->buf[i] = v;
        }
        Py_DECREF(seq);
        status = call_values(self);
        if (status > self->worst_success) return fail(self, status);
        Py_RETURN_NONE;
    }
    }
}

static void Call_dealloc(Call *self) {
    Py_XDECREF(self->on_error);
    free(self->vr);
    free(self->buf);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static PyObject *Call_new(PyTypeObject *type, PyObject *args, PyObject *kwargs) {
    int kind, release_gil, worst_success;
    PyObject *fn, *instance, *vrs, *on_error;
    Call *self;
    Py_ssize_t i;
    if (kwargs && PyDict_GET_SIZE(kwargs)) {
        PyErr_SetString(PyExc_TypeError, "Call takes no keyword arguments");
        return NULL;
    }
    if (!PyArg_ParseTuple(args, "iOOOpiO:Call", &kind, &fn, &instance, &vrs, &release_gil, &worst_success, &on_error))
        return NULL;
    if (kind < DO_STEP || kind > GET_BOOLEAN) {
        PyErr_Format(PyExc_ValueError, "kind = %d: expected DO_STEP, GET_REAL, SET_REAL, GET_INTEGER or GET_BOOLEAN", kind);
        return NULL;
    }
    if (!PyCallable_Check(on_error)) {
        PyErr_SetString(PyExc_TypeError, "on_error must be callable");
        return NULL;
    }
    if (!(self = (Call *)type->tp_alloc(type, 0))) return NULL;
    self->vectorcall = Call_vectorcall;
    self->kind = kind;
    self->release_gil = release_gil;
    self->worst_success = worst_success;
    self->fn = PyLong_AsVoidPtr(fn);
    self->instance = PyLong_AsVoidPtr(instance);
    self->on_error = Py_NewRef(on_error);
    if (PyErr_Occurred()) goto error;
    if (!self->fn) {
        PyErr_SetString(PyExc_ValueError, "the function address is NULL");
        goto error;
    }
    if (kind != DO_STEP) {
        PyObject *seq = PySequence_Fast(vrs, "vrs must be a sequence of value references");
        if (!seq) goto error;
        self->n = PySequence_Fast_GET_SIZE(seq);
        self->vr = malloc((size_t)(self->n + 1) * sizeof(unsigned int));
        self->buf = calloc((size_t)(self->n + 1), sizeof(double));
        if (!self->vr || !self->buf) {
            Py_DECREF(seq);
            PyErr_NoMemory();
            goto error;
        }
        for (i = 0; i < self->n; i++) {
            unsigned long v = PyLong_AsUnsignedLong(PySequence_Fast_GET_ITEM(seq, i));
            if (PyErr_Occurred() || v > 0xFFFFFFFFul) {
                Py_DECREF(seq);
                if (!PyErr_Occurred()) PyErr_SetString(PyExc_OverflowError, "value reference out of range");
                goto error;
            }
            self->vr[i] = (unsigned int)v;
        }
        Py_DECREF(seq);
    }
    return (PyObject *)self;
error:
    Py_DECREF(self);
    return NULL;
}

static PyObject *Call_call(PyObject *self, PyObject *args, PyObject *kwargs) { /* tp_call: the slow way in */
    return PyVectorcall_Call(self, args, kwargs);
}

static PyTypeObject CallType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "dmservo_orchestrator._fmicall.Call",
    .tp_doc = "One FMI function of one FMU instance (see fmicall.c).",
    .tp_basicsize = sizeof(Call),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_VECTORCALL,
    .tp_vectorcall_offset = offsetof(Call, vectorcall),
    .tp_new = Call_new,
    .tp_dealloc = (destructor)Call_dealloc,
    .tp_call = Call_call,
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, .m_name = "_fmicall", .m_doc = "FMI calls of the master's hot loop.", .m_size = -1,
};

PyMODINIT_FUNC PyInit__fmicall(void) {
    PyObject *m;
    if (PyType_Ready(&CallType) < 0) return NULL;
    if (!(m = PyModule_Create(&module))) return NULL;
    if (PyModule_AddObjectRef(m, "Call", (PyObject *)&CallType) < 0 || PyModule_AddIntConstant(m, "DO_STEP", DO_STEP) < 0
        || PyModule_AddIntConstant(m, "GET_REAL", GET_REAL) < 0 || PyModule_AddIntConstant(m, "SET_REAL", SET_REAL) < 0
        || PyModule_AddIntConstant(m, "GET_INTEGER", GET_INTEGER) < 0
        || PyModule_AddIntConstant(m, "GET_BOOLEAN", GET_BOOLEAN) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
