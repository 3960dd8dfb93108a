/* fmi2_python.c -- FMI 2.0 Co-Simulation wrapper hosting a pythonfmu Fmi2Slave class.
 *
 * Used in place of pythonfmu 0.7.0's libpythonfmu-export.so (binaries/linux64/<id>.so), which
 * turns every Python exception into fmi2Fatal, frees the Python instance and releases the GIL
 * twice, so that the host crashes on its next call. Here a Python exception becomes fmi2Error
 * with "<ExceptionType>: <str(exception)>" logged, and the instance stays usable.
 *
 * The Python side is pythonfmu's Fmi2Slave API: resources/slavemodule.txt names the module; the
 * class with the module's name is called with instance_name=, resources=, visible=; the FMI calls
 * map to setup_experiment, enter_/exit_initialization_mode, do_step, terminate, get_/set_<type>,
 * _get_fmu_state/_set_fmu_state and the static _fmu_state_to_bytes/_fmu_state_from_bytes; the
 * messages of Fmi2Slave.log() are taken from the object's log_queue after every call.
 *
 * Linking: the library is NOT linked against libpython (neither is pythonfmu's). The Python API
 * symbols come from the process: a Python host (fmpy, ...) provides them. In the FMUs this file is
 * binaries/linux64/fmi2_python.so, loaded by fmi2_loader.c (binaries/linux64/<model>.so), which
 * first loads a libpython into a C host that has none and tells ensure_python() which interpreter
 * to start as (dmservo_fmi2_python_start_as). Loaded directly by a C host, it needs libpython made
 * global first (LD_PRELOAD, or dlopen with RTLD_GLOBAL); fmi2Instantiate then starts Python itself.
 *
 * Build (done by dmservo.native.compile_wrapper):
 *     gcc -O2 -shared -fPIC -std=c99 -Wall -Wextra -Werror -fvisibility=hidden \
 *         -I<python include> -I<fmpy>/c-code fmi2_python.c -o fmi2_python.so
 */
#include <Python.h> /* first: it sets the feature-test macros */

#include <ctype.h>
#include <errno.h>
#include <limits.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

/* FMI 2.0 Co-Simulation states (bit masks, so that a set of states is one int). */
enum {
    S_INSTANTIATED = 1, S_INIT = 2, S_STEP_COMPLETE = 4, S_STEP_FAILED = 8, S_TERMINATED = 16, S_ERROR = 32,
    S_ANY = 63,
    /* the columns of the FMI 2.0 CS calling-sequence table */
    M_SET = S_INSTANTIATED | S_INIT | S_STEP_COMPLETE,
    M_GET = S_INIT | S_STEP_COMPLETE | S_STEP_FAILED | S_TERMINATED | S_ERROR,
    M_TERMINATE = S_STEP_COMPLETE | S_STEP_FAILED,
    M_STATUS = S_STEP_COMPLETE | S_STEP_FAILED | S_TERMINATED
};

/* The Python names used on every communication step, interned once per instance: a call by a
 * C string (PyObject_CallMethod) would build the name and parse a format on every call. */
enum { N_DO_STEP, N_LOG_QUEUE, N_SET_REAL, N_SET_INTEGER, N_SET_BOOLEAN, N_SET_STRING, N_GET_REAL, N_GET_INTEGER,
       N_GET_BOOLEAN, N_GET_STRING, N_NAMES };
static const char *const NAME[N_NAMES] = {"do_step", "log_queue", "set_real", "set_integer", "set_boolean",
                                          "set_string", "get_real", "get_integer", "get_boolean", "get_string"};

/* Optional fast paths, offered by the slave object (the project's SpecSlave does; any other
 * slave is called exactly as pythonfmu defines):
 *   _fmi2_real_attributes: a tuple indexed by value reference, the name of the attribute that
 *       holds that Real (get_real would return float(getattr(self, name))) or None;
 *   _fmi2_real_inputs: a tuple indexed by value reference, (name, lo, hi) for a Real input that
 *       set_real would store as is whenever lo < value < hi, or None.
 * fmi2GetReal then reads the attributes itself, and fmi2SetReal stores such values itself,
 * without a Python call; anything else (another value reference, a value outside (lo, hi), an
 * attribute that is no float) takes the slave's get_real/set_real, with its checks and errors. */
typedef struct {
    PyObject *name;
    double lo, hi;
} FastInput;

typedef struct {
    char *name, *resources;
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment env;
    int logging_on, visible, state;
    PyObject *cls, *obj;
    PyObject *strings; /* keeps the strings of the last fmi2GetString alive */
    PyObject *names[N_NAMES];
    PyObject **real_attr; /* [n_real_attr], owned references or NULL */
    Py_ssize_t n_real_attr;
    FastInput *real_in; /* [n_real_in], name NULL where there is none */
    Py_ssize_t n_real_in;
} Instance;

#define STATE_MAGIC 0x50594632u /* "PYF2" */
#define HEADER_SIZE 8           /* serialized state: "PYF2", FMI state, 3 zero bytes, Python bytes */

typedef struct {
    unsigned magic;
    int state;        /* the FMI state the instance was in */
    PyObject *py;     /* what _get_fmu_state returned */
    PyObject *bytes;  /* cache of _fmu_state_to_bytes(py) */
} SavedState;

typedef enum { T_REAL, T_INTEGER, T_BOOLEAN, T_STRING } VType;
static const char *const GET_METHOD[] = {"get_real", "get_integer", "get_boolean", "get_string"};
#define SET_NAME(c, t) ((c)->names[N_SET_REAL + (t)])
#define GET_NAME(c, t) ((c)->names[N_GET_REAL + (t)])
static const char *const SET_FN[] = {"fmi2SetReal", "fmi2SetInteger", "fmi2SetBoolean", "fmi2SetString"};
static const char *const GET_FN[] = {"fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean", "fmi2GetString"};

/* ---------------------------------------------------------------------------------------------
 * logging
 * ------------------------------------------------------------------------------------------- */
static const char *category_of(int status) {
    switch (status) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

/* The message is always an argument of "%s", never the format string. */
static void emit(Instance *c, int status, const char *category, const char *msg) {
    if (c->logger && (status >= fmi2Warning || c->logging_on))
        c->logger(c->env, c->name, (fmi2Status)status, category, "%s", msg);
}

static void log_fmt(Instance *c, int status, const char *fmt, ...) __attribute__((format(printf, 3, 4)));
static void log_fmt(Instance *c, int status, const char *fmt, ...) {
    char buf[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    emit(c, status, category_of(status), buf);
}

static const char *utf8(PyObject *s, const char *fallback) {
    const char *u = (s && PyUnicode_Check(s)) ? PyUnicode_AsUTF8(s) : NULL;
    if (!u) {
        PyErr_Clear();
        return fallback;
    }
    return u;
}

static PyObject *attr_str(PyObject *o, const char *name) { /* str(o.name) or NULL, never an error */
    PyObject *a = PyObject_GetAttrString(o, name), *s = NULL;
    if (a && a != Py_None) s = PyObject_Str(a);
    Py_XDECREF(a);
    if (!s) PyErr_Clear();
    return s;
}

/* Forwards and empties the slave's log_queue (GIL held, no exception set).
 * Returns the number of messages with a status of fmi2Warning or worse. */
static int drain(Instance *c) {
    PyObject *queue, *items = NULL;
    Py_ssize_t i, n;
    int serious = 0;
    if (!c->obj) return 0;
    queue = PyObject_GetAttr(c->obj, c->names[N_LOG_QUEUE]);
    if (!queue || !PyList_Check(queue)) goto out;
    n = PyList_GET_SIZE(queue);
    if (n == 0) goto out;
    /* take the messages out first: the logger may run Python code */
    items = PyList_GetSlice(queue, 0, n);
    if (!items || PyList_SetSlice(queue, 0, n, NULL) < 0) goto out;
    for (i = 0; i < n; i++) {
        PyObject *m = PyList_GET_ITEM(items, i);
        PyObject *st = PyObject_GetAttrString(m, "status");
        long status = st ? PyLong_AsLong(st) : -1;
        PyObject *cat, *msg;
        Py_XDECREF(st);
        if (PyErr_Occurred() || status < fmi2OK || status > fmi2Fatal) {
            PyErr_Clear();
            status = fmi2Warning;
        }
        cat = attr_str(m, "category");
        msg = attr_str(m, "msg");
        if (status >= fmi2Warning) serious++;
        emit(c, (int)status, utf8(cat, category_of((int)status)), utf8(msg, "(log message without text)"));
        Py_XDECREF(cat);
        Py_XDECREF(msg);
    }
out:
    Py_XDECREF(items);
    Py_XDECREF(queue);
    PyErr_Clear();
    return serious;
}

/* A Python call failed (GIL held, exception set): log "<prefix><Type>: <str(exc)>" at fmi2Error,
 * clear the exception and return fmi2Error. With loggingOn, the traceback follows at fmi2OK. */
static fmi2Status py_error(Instance *c, const char *prefix) {
    PyObject *exc, *name = NULL, *str = NULL, *text = NULL, *tb = NULL;
#if PY_VERSION_HEX >= 0x030C0000
    exc = PyErr_GetRaisedException();
#else
    PyObject *type, *trace;
    PyErr_Fetch(&type, &exc, &trace);
    PyErr_NormalizeException(&type, &exc, &trace);
    if (exc && trace) PyException_SetTraceback(exc, trace);
    Py_XDECREF(type);
    Py_XDECREF(trace);
#endif
    if (exc) {
        name = PyObject_GetAttrString((PyObject *)Py_TYPE(exc), "__name__");
        str = PyObject_Str(exc);
        if (name && str) text = PyUnicode_FromFormat("%s%S: %S", prefix ? prefix : "", name, str);
        PyErr_Clear();
        if (c->logging_on) {
            PyObject *mod = PyImport_ImportModule("traceback");
            PyObject *lines = mod ? PyObject_CallMethod(mod, "format_exception", "O", exc) : NULL;
            PyObject *sep = lines ? PyUnicode_FromString("") : NULL;
            tb = sep ? PyUnicode_Join(sep, lines) : NULL;
            Py_XDECREF(sep);
            Py_XDECREF(lines);
            Py_XDECREF(mod);
            PyErr_Clear();
        }
    }
    Py_XDECREF(name);
    Py_XDECREF(str);
    Py_XDECREF(exc);
    drain(c);
    emit(c, fmi2Error, "logStatusError", utf8(text, "Python error (the exception could not be formatted)"));
    if (tb) emit(c, fmi2OK, "logAll", utf8(tb, ""));
    Py_XDECREF(text);
    Py_XDECREF(tb);
    return fmi2Error;
}

/* The end of a call into Python whose result is not used. Steals r. */
static fmi2Status done(Instance *c, PyObject *r) {
    if (!r) return py_error(c, NULL);
    Py_DECREF(r);
    drain(c);
    return fmi2OK;
}

static const char *state_name(int s) {
    switch (s) {
    case S_INSTANTIATED: return "Instantiated";
    case S_INIT: return "InitializationMode";
    case S_STEP_COMPLETE: return "StepComplete";
    case S_STEP_FAILED: return "StepFailed";
    case S_TERMINATED: return "Terminated";
    default: return "Error";
    }
}

/* Is fn allowed now? Logs why not. A NULL instance cannot log: the caller returns fmi2Error. */
static int allowed(Instance *c, const char *fn, int mask) {
    if (!c) return 0;
    if (c->state & mask) return 1;
    log_fmt(c, fmi2Error, "%s must not be called in state %s", fn, state_name(c->state));
    return 0;
}

static int not_null(Instance *c, const char *fn, const void *p, const char *what) {
    if (p) return 1;
    log_fmt(c, fmi2Error, "%s: %s must not be NULL", fn, what);
    return 0;
}

/* ---------------------------------------------------------------------------------------------
 * instantiation
 * ------------------------------------------------------------------------------------------- */
static char *copy_string(const char *s) {
    size_t n = strlen(s) + 1;
    char *d = malloc(n);
    if (d) memcpy(d, s, n);
    return d;
}

static int hex_value(char h) { return isdigit((unsigned char)h) ? h - '0' : tolower((unsigned char)h) - 'a' + 10; }

/* "file:///p", "file://localhost/p", "file:/p" or "/p" -> "/p", percent-decoded; else NULL */
static char *uri_to_path(const char *uri) {
    const char *p = uri;
    char *out, *o;
    if (strncmp(p, "file://", 7) == 0) {
        p += 7;
        if (strncmp(p, "localhost/", 10) == 0) p += 9;
    } else if (strncmp(p, "file:", 5) == 0) {
        p += 5;
    }
    if (*p != '/' || !(out = malloc(strlen(p) + 1))) return NULL;
    for (o = out; *p; p++) {
        if (p[0] == '%' && isxdigit((unsigned char)p[1]) && isxdigit((unsigned char)p[2])) {
            *o++ = (char)(hex_value(p[1]) * 16 + hex_value(p[2]));
            p += 2;
        } else {
            *o++ = *p;
        }
    }
    *o = '\0';
    while (o - out > 1 && o[-1] == '/') *--o = '\0';
    return out;
}

/* First line of <resources>/slavemodule.txt, stripped; logs and returns NULL on failure. */
static char *read_module_name(Instance *c) {
    char line[512], *start, *end, *name = NULL;
    size_t n = strlen(c->resources) + sizeof "/slavemodule.txt";
    char *file = malloc(n);
    FILE *f;
    if (!file) return NULL;
    snprintf(file, n, "%s/slavemodule.txt", c->resources);
    if (!(f = fopen(file, "r"))) {
        log_fmt(c, fmi2Error, "fmi2Instantiate: cannot read %s: %s", file, strerror(errno));
    } else {
        if (fgets(line, sizeof line, f)) {
            for (start = line; isspace((unsigned char)*start); start++) {}
            for (end = start + strlen(start); end > start && isspace((unsigned char)end[-1]); end--) {}
            *end = '\0';
            if (*start) name = copy_string(start);
        }
        fclose(f);
        if (!name) log_fmt(c, fmi2Error, "fmi2Instantiate: %s does not name a Python module", file);
    }
    free(file);
    return name;
}

/* Python is initialized once per process; the lock guards it and the interpreter to start as. */
static pthread_mutex_t py_init_lock = PTHREAD_MUTEX_INITIALIZER;
static char py_executable[PATH_MAX], py_home[PATH_MAX];

/* Called by the loader (fmi2_loader.c) when it loaded libpython into a process that had none:
 * the python executable to start as (a venv's python brings its site-packages, as when it runs a
 * script) or, when that is empty, the installation prefix to use as home. Either may be empty. */
__attribute__((visibility("default"))) void dmservo_fmi2_python_start_as(const char *executable, const char *home) {
    pthread_mutex_lock(&py_init_lock);
    snprintf(py_executable, sizeof py_executable, "%s", executable ? executable : "");
    snprintf(py_home, sizeof py_home, "%s", home ? home : "");
    pthread_mutex_unlock(&py_init_lock);
}

/* Starts Python in a C host (libpython loaded by the loader or preloaded) and drops the GIL; in a
 * Python host there is nothing to do. The configuration reads the environment (PYTHONHOME,
 * PYTHONPATH) as python does; signal handlers stay the host's. Returns 0, logged, on failure. */
static int ensure_python(Instance *c) {
    int ok = 1;
    pthread_mutex_lock(&py_init_lock);
    if (!Py_IsInitialized()) {
        PyConfig config;
        PyStatus st;
        PyConfig_InitPythonConfig(&config);
        config.install_signal_handlers = 0;
        st = py_executable[0] ? PyConfig_SetBytesString(&config, &config.executable, py_executable)
             : (py_home[0] && !getenv("PYTHONHOME")) ? PyConfig_SetBytesString(&config, &config.home, py_home)
                                                     : PyStatus_Ok();
        if (!PyStatus_Exception(st)) st = Py_InitializeFromConfig(&config);
        PyConfig_Clear(&config);
        if (PyStatus_Exception(st)) {
            log_fmt(c, fmi2Error, "fmi2Instantiate: Python could not start (executable %s, home %s): %s%s%s",
                    py_executable[0] ? py_executable : "(default)", py_home[0] ? py_home : "(default)",
                    st.func ? st.func : "", st.func ? ": " : "", st.err_msg ? st.err_msg : "exit requested");
            ok = 0;
        } else {
            PyEval_SaveThread();
        }
    }
    pthread_mutex_unlock(&py_init_lock);
    return ok;
}

/* sys.path[0] = resources (if absent), import the module, cls = module.<module>. GIL held. */
static int load_class(Instance *c, const char *module) {
    PyObject *path = PySys_GetObject("path"); /* borrowed */
    PyObject *res = PyUnicode_DecodeFSDefault(c->resources), *mod;
    int has = -1;
    if (res && path && PyList_Check(path)) {
        has = PySequence_Contains(path, res);
        if (has == 0) has = PyList_Insert(path, 0, res) == 0 ? 1 : -1;
    } else if (res) {
        PyErr_SetString(PyExc_RuntimeError, "sys.path is not a list");
    }
    Py_XDECREF(res);
    if (has != 1) return 0;
    if (!(mod = PyImport_ImportModule(module))) return 0;
    c->cls = PyObject_GetAttrString(mod, module);
    Py_DECREF(mod);
    return c->cls != NULL;
}

static PyObject *new_object(Instance *c) { /* cls(instance_name=, resources=, visible=); GIL held */
    PyObject *args = PyTuple_New(0), *obj = NULL;
    PyObject *kwargs = Py_BuildValue("{s:s,s:s,s:O}", "instance_name", c->name, "resources", c->resources,
                                     "visible", c->visible ? Py_True : Py_False);
    if (args && kwargs) obj = PyObject_Call(c->cls, args, kwargs);
    Py_XDECREF(args);
    Py_XDECREF(kwargs);
    return obj;
}

static void drop_fast_paths(Instance *c) { /* GIL held */
    Py_ssize_t i;
    for (i = 0; i < c->n_real_attr; i++) Py_XDECREF(c->real_attr[i]);
    for (i = 0; i < c->n_real_in; i++) Py_XDECREF(c->real_in[i].name);
    free(c->real_attr);
    free(c->real_in);
    c->real_attr = NULL;
    c->real_in = NULL;
    c->n_real_attr = c->n_real_in = 0;
}

/* Reads the slave's optional fast-path tables (see FastInput); without them, or when they are
 * malformed, every call goes to the slave's methods. GIL held, never leaves an exception. */
static void fetch_fast_paths(Instance *c) {
    PyObject *a, *e;
    Py_ssize_t i, n;
    drop_fast_paths(c);
    a = PyObject_GetAttrString(c->obj, "_fmi2_real_attributes");
    if (a && PyTuple_Check(a) && (n = PyTuple_GET_SIZE(a)) > 0 && (c->real_attr = calloc((size_t)n, sizeof(PyObject *)))) {
        c->n_real_attr = n;
        for (i = 0; i < n; i++)
            if (PyUnicode_Check(e = PyTuple_GET_ITEM(a, i))) c->real_attr[i] = Py_NewRef(e);
    }
    Py_XDECREF(a);
    a = PyObject_GetAttrString(c->obj, "_fmi2_real_inputs");
    if (a && PyTuple_Check(a) && (n = PyTuple_GET_SIZE(a)) > 0 && (c->real_in = calloc((size_t)n, sizeof(FastInput)))) {
        c->n_real_in = n;
        for (i = 0; i < n; i++) {
            double lo, hi;
            e = PyTuple_GET_ITEM(a, i);
            if (!PyTuple_Check(e) || PyTuple_GET_SIZE(e) != 3 || !PyUnicode_Check(PyTuple_GET_ITEM(e, 0))) continue;
            lo = PyFloat_AsDouble(PyTuple_GET_ITEM(e, 1));
            hi = PyFloat_AsDouble(PyTuple_GET_ITEM(e, 2));
            if (PyErr_Occurred()) {
                PyErr_Clear();
                continue;
            }
            c->real_in[i].name = Py_NewRef(PyTuple_GET_ITEM(e, 0));
            c->real_in[i].lo = lo;
            c->real_in[i].hi = hi;
        }
    }
    Py_XDECREF(a);
    PyErr_Clear();
}

static void free_instance(Instance *c) {
    if ((c->obj || c->cls || c->strings || c->names[0]) && Py_IsInitialized()) { /* not after Py_Finalize */
        PyGILState_STATE g = PyGILState_Ensure();
        int i;
        for (i = 0; i < N_NAMES; i++) Py_CLEAR(c->names[i]);
        drop_fast_paths(c);
        Py_CLEAR(c->strings);
        Py_CLEAR(c->obj);
        Py_CLEAR(c->cls);
        PyGILState_Release(g);
    }
    free(c->name);
    free(c->resources);
    free(c);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Instance *c;
    char *module = NULL, prefix[640];
    int ok = 0;
    (void)fmuGUID;
    if (!functions || !(c = calloc(1, sizeof *c))) return NULL;
    c->logger = functions->logger;
    c->env = functions->componentEnvironment;
    c->logging_on = loggingOn;
    c->visible = visible;
    if (!(c->name = copy_string(instanceName ? instanceName : ""))) goto fail;
    if (fmuType != fmi2CoSimulation) {
        log_fmt(c, fmi2Error, "fmi2Instantiate: only fmi2CoSimulation is supported (fmuType = %d)", (int)fmuType);
        goto fail;
    }
    if (!fmuResourceLocation || !(c->resources = uri_to_path(fmuResourceLocation))) {
        log_fmt(c, fmi2Error, "fmi2Instantiate: resourceLocation %s is not a file URI",
                fmuResourceLocation ? fmuResourceLocation : "(NULL)");
        goto fail;
    }
    if (!(module = read_module_name(c))) goto fail;
    if (!ensure_python(c)) {
        free(module);
        goto fail;
    }
    {
        PyGILState_STATE g = PyGILState_Ensure();
        int i;
        for (ok = 1, i = 0; ok && i < N_NAMES; i++) ok = (c->names[i] = PyUnicode_InternFromString(NAME[i])) != NULL;
        ok = ok && load_class(c, module) && (c->obj = new_object(c)) != NULL;
        if (ok) {
            fetch_fast_paths(c);
            drain(c);
        } else {
            snprintf(prefix, sizeof prefix, "fmi2Instantiate: cannot create the Python slave %s from %s: ", module,
                     c->resources);
            py_error(c, prefix);
        }
        PyGILState_Release(g);
    }
    free(module);
    if (!ok) goto fail;
    c->state = S_INSTANTIATED;
    return c;
fail:
    free_instance(c);
    return NULL;
}

void fmi2FreeInstance(fmi2Component c) {
    if (c) free_instance((Instance *)c);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c_, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    Instance *c = c_;
    (void)nCategories;
    (void)categories;
    if (!allowed(c, "fmi2SetDebugLogging", S_ANY)) return fmi2Error;
    c->logging_on = loggingOn;
    return fmi2OK;
}

/* ---------------------------------------------------------------------------------------------
 * initialization, stepping, termination
 * ------------------------------------------------------------------------------------------- */
fmi2Status fmi2SetupExperiment(fmi2Component c_, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    Instance *c = c_;
    PyGILState_STATE g;
    PyObject *stop, *tol, *r = NULL;
    fmi2Status s;
    if (!allowed(c, "fmi2SetupExperiment", S_INSTANTIATED)) return fmi2Error;
    g = PyGILState_Ensure();
    stop = stopTimeDefined ? PyFloat_FromDouble(stopTime) : Py_NewRef(Py_None);
    tol = toleranceDefined ? PyFloat_FromDouble(tolerance) : Py_NewRef(Py_None);
    if (stop && tol) r = PyObject_CallMethod(c->obj, "setup_experiment", "dOO", startTime, stop, tol);
    Py_XDECREF(stop);
    Py_XDECREF(tol);
    s = done(c, r);
    PyGILState_Release(g);
    return s;
}

static fmi2Status call_void(Instance *c, const char *method) {
    PyGILState_STATE g = PyGILState_Ensure();
    fmi2Status s = done(c, PyObject_CallMethod(c->obj, method, NULL));
    PyGILState_Release(g);
    return s;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c_) {
    Instance *c = c_;
    fmi2Status s;
    if (!allowed(c, "fmi2EnterInitializationMode", S_INSTANTIATED)) return fmi2Error;
    s = call_void(c, "enter_initialization_mode");
    if (s == fmi2OK) c->state = S_INIT;
    return s;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c_) {
    Instance *c = c_;
    fmi2Status s;
    if (!allowed(c, "fmi2ExitInitializationMode", S_INIT)) return fmi2Error;
    s = call_void(c, "exit_initialization_mode");
    c->state = s == fmi2OK ? S_STEP_COMPLETE : S_ERROR;
    return s;
}

fmi2Status fmi2Terminate(fmi2Component c_) {
    Instance *c = c_;
    fmi2Status s;
    if (!allowed(c, "fmi2Terminate", M_TERMINATE)) return fmi2Error;
    s = call_void(c, "terminate");
    if (s == fmi2OK) c->state = S_TERMINATED;
    return s;
}

fmi2Status fmi2Reset(fmi2Component c_) {
    Instance *c = c_;
    PyGILState_STATE g;
    PyObject *obj;
    fmi2Status s = fmi2OK;
    if (!allowed(c, "fmi2Reset", S_ANY)) return fmi2Error;
    g = PyGILState_Ensure();
    if ((obj = new_object(c))) {
        PyObject *old = c->obj;
        c->obj = obj;
        Py_DECREF(old);
        Py_CLEAR(c->strings);
        fetch_fast_paths(c);
        drain(c);
        c->state = S_INSTANTIATED;
    } else {
        s = py_error(c, "fmi2Reset: cannot create a new Python slave: ");
        c->state = S_ERROR; /* the old object is kept, so that the instance can still be freed */
    }
    PyGILState_Release(g);
    return s;
}

fmi2Status fmi2DoStep(fmi2Component c_, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    Instance *c = c_;
    PyGILState_STATE g;
    PyObject *r;
    fmi2Status s;
    int truth;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!allowed(c, "fmi2DoStep", S_STEP_COMPLETE)) return fmi2Error;
    g = PyGILState_Ensure();
    {
        PyObject *args[3] = {c->obj, PyFloat_FromDouble(currentCommunicationPoint),
                             PyFloat_FromDouble(communicationStepSize)};
        r = (args[1] && args[2]) ? PyObject_VectorcallMethod(c->names[N_DO_STEP], args, 3, NULL) : NULL;
        Py_XDECREF(args[1]);
        Py_XDECREF(args[2]);
    }
    if (r == Py_None) {
        Py_CLEAR(r);
        PyErr_SetString(PyExc_TypeError, "do_step returned None, expected True or False");
    }
    truth = r ? PyObject_IsTrue(r) : -1;
    Py_XDECREF(r);
    if (truth < 0) {
        s = py_error(c, NULL);
    } else {
        int slave_logged = drain(c);
        s = truth ? fmi2OK : fmi2Discard;
        if (!truth && !slave_logged)
            log_fmt(c, fmi2Discard, "do_step returned False (t = %g, h = %g)", currentCommunicationPoint,
                    communicationStepSize);
    }
    PyGILState_Release(g);
    c->state = s == fmi2OK ? S_STEP_COMPLETE : s == fmi2Discard ? S_STEP_FAILED : S_ERROR;
    return s;
}

/* ---------------------------------------------------------------------------------------------
 * variables
 * ------------------------------------------------------------------------------------------- */
static PyObject *vr_list(const fmi2ValueReference vr[], size_t nvr) {
    PyObject *list = PyList_New((Py_ssize_t)nvr), *item;
    size_t i;
    for (i = 0; list && i < nvr; i++) {
        if (!(item = PyLong_FromUnsignedLong(vr[i]))) Py_CLEAR(list);
        else PyList_SET_ITEM(list, (Py_ssize_t)i, item);
    }
    return list;
}

/* set_<type>(vrs, values) on the slave. GIL held. */
static fmi2Status set_python(Instance *c, VType t, const fmi2ValueReference vr[], size_t nvr, const void *value) {
    PyObject *vrs, *values, *item, *r = NULL;
    size_t i;
    vrs = vr_list(vr, nvr);
    values = PyList_New((Py_ssize_t)nvr);
    for (i = 0; vrs && values && i < nvr; i++) {
        switch (t) {
        case T_REAL: item = PyFloat_FromDouble(((const fmi2Real *)value)[i]); break;
        case T_INTEGER: item = PyLong_FromLong(((const fmi2Integer *)value)[i]); break;
        case T_BOOLEAN: item = PyBool_FromLong(((const fmi2Boolean *)value)[i]); break;
        default: {
            fmi2String str = ((const fmi2String *)value)[i];
            item = PyUnicode_FromString(str ? str : "");
        }
        }
        if (!item) Py_CLEAR(values);
        else PyList_SET_ITEM(values, (Py_ssize_t)i, item);
    }
    if (vrs && values) {
        PyObject *args[3] = {c->obj, vrs, values};
        r = PyObject_VectorcallMethod(SET_NAME(c, t), args, 3, NULL);
    }
    Py_XDECREF(vrs);
    Py_XDECREF(values);
    return done(c, r); /* a rejected value leaves the FMI state as it was */
}

/* Real inputs the slave stores as is (see FastInput): set here, one by one in order as set_real
 * would; any other value goes to set_real alone. GIL held. */
static fmi2Status set_reals_fast(Instance *c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    size_t i;
    for (i = 0; i < nvr; i++) {
        const FastInput *in = (Py_ssize_t)vr[i] < c->n_real_in ? &c->real_in[vr[i]] : NULL;
        double v = value[i];
        if (in && in->name && in->lo < v && v < in->hi) {
            PyObject *f = PyFloat_FromDouble(v);
            int rc = f ? PyObject_SetAttr(c->obj, in->name, f) : -1;
            Py_XDECREF(f);
            if (rc < 0) return py_error(c, NULL);
        } else {
            fmi2Status s = set_python(c, T_REAL, &vr[i], 1, &value[i]);
            if (s != fmi2OK) return s;
        }
    }
    drain(c);
    return fmi2OK;
}

static fmi2Status set_values(fmi2Component c_, VType t, const fmi2ValueReference vr[], size_t nvr,
                             const void *value) {
    Instance *c = c_;
    PyGILState_STATE g;
    fmi2Status s;
    if (!allowed(c, SET_FN[t], M_SET)) return fmi2Error;
    if (nvr && !(not_null(c, SET_FN[t], vr, "vr") && not_null(c, SET_FN[t], value, "value"))) return fmi2Error;
    g = PyGILState_Ensure();
    s = (t == T_REAL && c->real_in) ? set_reals_fast(c, vr, nvr, value) : set_python(c, t, vr, nvr, value);
    PyGILState_Release(g);
    return s;
}

/* Converts item i of a get_<type> result into out[i]; 0 if it does not fit the type. */
static int convert(VType t, PyObject *item, void *out, size_t i) {
    switch (t) {
    case T_REAL: {
        double d = PyFloat_AsDouble(item);
        if (d == -1.0 && PyErr_Occurred()) return 0;
        ((fmi2Real *)out)[i] = d;
        return 1;
    }
    case T_INTEGER: {
        long v = PyFloat_Check(item) ? -1 : PyLong_AsLong(item);
        if (PyFloat_Check(item) || (v == -1 && PyErr_Occurred()) || v < INT_MIN || v > INT_MAX) return 0;
        ((fmi2Integer *)out)[i] = (fmi2Integer)v;
        return 1;
    }
    case T_BOOLEAN: {
        int b = (PyLong_Check(item) || PyNumber_Check(item)) ? PyObject_IsTrue(item) : -1;
        if (b < 0) return 0;
        ((fmi2Boolean *)out)[i] = b ? fmi2True : fmi2False;
        return 1;
    }
    default: {
        const char *s = PyUnicode_Check(item) ? PyUnicode_AsUTF8(item) : NULL;
        if (!s) return 0;
        ((fmi2String *)out)[i] = s; /* valid while c->strings keeps the str alive */
        return 1;
    }
    }
}

static fmi2Status get_values(fmi2Component c_, VType t, const fmi2ValueReference vr[], size_t nvr, void *value) {
    static const size_t SIZE[] = {sizeof(fmi2Real), sizeof(fmi2Integer), sizeof(fmi2Boolean), sizeof(fmi2String)};
    static const char *const EXPECTED[] = {"a float", "an int in the fmi2Integer range", "a bool", "a str"};
    Instance *c = c_;
    PyGILState_STATE g;
    PyObject *vrs, *r = NULL;
    fmi2Status s = fmi2Error;
    double small[32]; /* the values are converted here first: value[] is written only on success */
    void *tmp = small;
    size_t i;
    if (!allowed(c, GET_FN[t], M_GET)) return fmi2Error;
    if (nvr && !(not_null(c, GET_FN[t], vr, "vr") && not_null(c, GET_FN[t], value, "value"))) return fmi2Error;
    if ((nvr + 1) * SIZE[t] > sizeof small && !(tmp = malloc((nvr + 1) * SIZE[t]))) return fmi2Error;
    g = PyGILState_Ensure();
    if (t == T_REAL && c->real_attr) { /* the attributes themselves, see FastInput */
        for (i = 0; i < nvr; i++) {
            PyObject *name = (Py_ssize_t)vr[i] < c->n_real_attr ? c->real_attr[vr[i]] : NULL, *v;
            double d;
            if (!name || !(v = PyObject_GetAttr(c->obj, name))) break;
            d = PyFloat_AsDouble(v);
            Py_DECREF(v);
            if (d == -1.0 && PyErr_Occurred()) break;
            ((fmi2Real *)tmp)[i] = d;
        }
        if (i == nvr) {
            if (nvr) memcpy(value, tmp, nvr * SIZE[t]);
            drain(c);
            PyGILState_Release(g);
            if (tmp != small) free(tmp);
            return fmi2OK;
        }
        PyErr_Clear(); /* get_real decides: it returns the values or raises its own error */
    }
    if ((vrs = vr_list(vr, nvr))) {
        PyObject *args[2] = {c->obj, vrs};
        r = PyObject_VectorcallMethod(GET_NAME(c, t), args, 2, NULL);
        Py_DECREF(vrs);
    }
    if (r && t == T_STRING && PyList_Check(r)) /* a tuple copy keeps the str objects alive */
        Py_SETREF(r, PyList_AsTuple(r));
    else if (r && !PyList_Check(r)) {
        PyErr_Format(PyExc_TypeError, "%s returned %.100s, expected a list", GET_METHOD[t], Py_TYPE(r)->tp_name);
        Py_CLEAR(r);
    }
    if (r && PySequence_Fast_GET_SIZE(r) != (Py_ssize_t)nvr) {
        PyErr_Format(PyExc_ValueError, "%s returned %zd values for %zu value references", GET_METHOD[t],
                     PySequence_Fast_GET_SIZE(r), nvr);
    } else if (r) {
        for (i = 0; i < nvr; i++) {
            PyObject *item = PySequence_Fast_GET_ITEM(r, (Py_ssize_t)i);
            if (!convert(t, item, tmp, i)) {
                PyErr_Clear();
                PyErr_Format(PyExc_TypeError, "%s returned %R for value reference %u, expected %s",
                             GET_METHOD[t], item, vr[i], EXPECTED[t]);
                break;
            }
        }
        if (i == nvr) {
            if (nvr) memcpy(value, tmp, nvr * SIZE[t]);
            if (t == T_STRING) Py_XSETREF(c->strings, Py_NewRef(r));
            s = fmi2OK;
        }
    }
    Py_XDECREF(r);
    if (s == fmi2OK) drain(c);
    else s = py_error(c, NULL);
    PyGILState_Release(g);
    if (tmp != small) free(tmp);
    return s;
}

#define ACCESSORS(Type, T)                                                                                     \
    fmi2Status fmi2Set##Type(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2##Type value[]) { \
        return set_values(c, T, vr, nvr, value);                                                                   \
    }                                                                                                              \
    fmi2Status fmi2Get##Type(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2##Type value[]) {       \
        return get_values(c, T, vr, nvr, value);                                                                   \
    }
ACCESSORS(Real, T_REAL)
ACCESSORS(Integer, T_INTEGER)
ACCESSORS(Boolean, T_BOOLEAN)
ACCESSORS(String, T_STRING)

/* ---------------------------------------------------------------------------------------------
 * FMU state: an opaque SavedState holding the Python object of _get_fmu_state
 * ------------------------------------------------------------------------------------------- */
static SavedState *saved(Instance *c, const char *fn, fmi2FMUstate st) {
    SavedState *s = st;
    if (!not_null(c, fn, st, "FMUstate")) return NULL;
    if (s->magic == STATE_MAGIC) return s;
    log_fmt(c, fmi2Error, "%s: the FMUstate was not made by this FMU (or was freed)", fn);
    return NULL;
}

/* *out = a new or reused SavedState holding py (reference stolen). GIL held. */
static fmi2Status store_state(Instance *c, const char *fn, fmi2FMUstate *out, PyObject *py, int state) {
    SavedState *s = *out ? saved(c, fn, *out) : calloc(1, sizeof(SavedState));
    if (!s) {
        Py_DECREF(py);
        if (*out) return fmi2Error; /* saved() has logged */
        PyErr_NoMemory();
        return py_error(c, NULL);
    }
    Py_XSETREF(s->py, py);
    Py_CLEAR(s->bytes);
    s->magic = STATE_MAGIC;
    s->state = state;
    *out = s;
    drain(c);
    return fmi2OK;
}

fmi2Status fmi2GetFMUstate(fmi2Component c_, fmi2FMUstate *FMUstate) {
    Instance *c = c_;
    PyGILState_STATE g;
    PyObject *py;
    fmi2Status s;
    if (!allowed(c, "fmi2GetFMUstate", S_ANY) || !not_null(c, "fmi2GetFMUstate", FMUstate, "FMUstate pointer"))
        return fmi2Error;
    g = PyGILState_Ensure();
    py = PyObject_CallMethod(c->obj, "_get_fmu_state", NULL);
    s = py ? store_state(c, "fmi2GetFMUstate", FMUstate, py, c->state) : py_error(c, NULL);
    PyGILState_Release(g);
    return s;
}

fmi2Status fmi2SetFMUstate(fmi2Component c_, fmi2FMUstate FMUstate) {
    Instance *c = c_;
    SavedState *st;
    PyGILState_STATE g;
    fmi2Status s;
    if (!allowed(c, "fmi2SetFMUstate", S_ANY) || !(st = saved(c, "fmi2SetFMUstate", FMUstate))) return fmi2Error;
    g = PyGILState_Ensure();
    s = done(c, PyObject_CallMethod(c->obj, "_set_fmu_state", "O", st->py));
    PyGILState_Release(g);
    if (s == fmi2OK) c->state = st->state; /* the FMI state is part of the FMU state */
    return s;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c_, fmi2FMUstate *FMUstate) {
    Instance *c = c_;
    SavedState *st;
    PyGILState_STATE g;
    if (!c) return fmi2Error;
    if (!FMUstate || !*FMUstate) return fmi2OK;
    if (!(st = saved(c, "fmi2FreeFMUstate", *FMUstate))) return fmi2Error;
    if (Py_IsInitialized()) {
        g = PyGILState_Ensure();
        Py_CLEAR(st->py);
        Py_CLEAR(st->bytes);
        PyGILState_Release(g);
    }
    st->magic = 0;
    free(st);
    *FMUstate = NULL;
    return fmi2OK;
}

/* cls._fmu_state_to_bytes(state), cached in the SavedState (borrowed). GIL held. */
static PyObject *state_bytes(Instance *c, SavedState *st) {
    if (!st->bytes) {
        PyObject *b = PyObject_CallMethod(c->cls, "_fmu_state_to_bytes", "O", st->py);
        if (b && !PyBytes_Check(b)) {
            PyErr_Format(PyExc_TypeError, "_fmu_state_to_bytes returned %.100s, expected bytes", Py_TYPE(b)->tp_name);
            Py_CLEAR(b);
        }
        st->bytes = b;
    }
    return st->bytes;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c_, fmi2FMUstate FMUstate, size_t *size) {
    Instance *c = c_;
    SavedState *st;
    PyGILState_STATE g;
    PyObject *b;
    fmi2Status s = fmi2OK;
    if (!allowed(c, "fmi2SerializedFMUstateSize", S_ANY) || !(st = saved(c, "fmi2SerializedFMUstateSize", FMUstate))
        || !not_null(c, "fmi2SerializedFMUstateSize", size, "size"))
        return fmi2Error;
    g = PyGILState_Ensure();
    if ((b = state_bytes(c, st))) *size = HEADER_SIZE + (size_t)PyBytes_GET_SIZE(b);
    else s = py_error(c, NULL);
    PyGILState_Release(g);
    return s;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c_, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    Instance *c = c_;
    SavedState *st;
    PyGILState_STATE g;
    PyObject *b;
    fmi2Status s = fmi2Error;
    if (!allowed(c, "fmi2SerializeFMUstate", S_ANY) || !(st = saved(c, "fmi2SerializeFMUstate", FMUstate))
        || !not_null(c, "fmi2SerializeFMUstate", serializedState, "serializedState"))
        return fmi2Error;
    g = PyGILState_Ensure();
    if (!(b = state_bytes(c, st))) {
        s = py_error(c, NULL);
    } else {
        size_t need = HEADER_SIZE + (size_t)PyBytes_GET_SIZE(b);
        if (size < need) {
            log_fmt(c, fmi2Error, "fmi2SerializeFMUstate: the buffer has %zu bytes, the state needs %zu", size, need);
        } else {
            memset(serializedState, 0, HEADER_SIZE);
            memcpy(serializedState, "PYF2", 4);
            serializedState[4] = (fmi2Byte)st->state;
            memcpy(serializedState + HEADER_SIZE, PyBytes_AS_STRING(b), need - HEADER_SIZE);
            s = fmi2OK;
        }
    }
    PyGILState_Release(g);
    return s;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c_, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    Instance *c = c_;
    PyGILState_STATE g;
    PyObject *b, *py = NULL;
    fmi2Status s;
    int state;
    if (!allowed(c, "fmi2DeSerializeFMUstate", S_ANY)
        || !not_null(c, "fmi2DeSerializeFMUstate", FMUstate, "FMUstate pointer"))
        return fmi2Error;
    state = (serializedState && size >= HEADER_SIZE) ? (unsigned char)serializedState[4] : 0;
    if (state == 0 || memcmp(serializedState, "PYF2", 4) != 0 || (state & (state - 1)) || state > S_ERROR) {
        log_fmt(c, fmi2Error, "fmi2DeSerializeFMUstate: the %zu bytes are not a state serialized by this FMU", size);
        return fmi2Error;
    }
    g = PyGILState_Ensure();
    b = PyBytes_FromStringAndSize(serializedState + HEADER_SIZE, (Py_ssize_t)(size - HEADER_SIZE));
    if (b) {
        py = PyObject_CallMethod(c->cls, "_fmu_state_from_bytes", "O", b);
        Py_DECREF(b);
    }
    s = py ? store_state(c, "fmi2DeSerializeFMUstate", FMUstate, py, state) : py_error(c, NULL);
    PyGILState_Release(g);
    return s;
}

/* ---------------------------------------------------------------------------------------------
 * not supported, status
 * ------------------------------------------------------------------------------------------- */
static fmi2Status unsupported(fmi2Component c, const char *fn) {
    if (c) log_fmt((Instance *)c, fmi2Error, "%s is not supported by this FMU", fn);
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown, (void)dvUnknown;
    return unsupported(c, "fmi2GetDirectionalDerivative");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives");
}

fmi2Status fmi2CancelStep(fmi2Component c) { return unsupported(c, "fmi2CancelStep"); }

static fmi2Status no_status(fmi2Component c_, const char *fn, int kind) {
    Instance *c = c_;
    if (!allowed(c, fn, M_STATUS)) return fmi2Error;
    if (c->logging_on) log_fmt(c, fmi2Discard, "%s: status kind %d is not provided by this FMU", fn, kind);
    return fmi2Discard;
}

#define NO_STATUS(Name, VT)                                                         \
    fmi2Status fmi2Get##Name(fmi2Component c, const fmi2StatusKind s, VT *value) { \
        (void)value;                                                                \
        return no_status(c, "fmi2Get" #Name, s);                                    \
    }
NO_STATUS(Status, fmi2Status)
NO_STATUS(RealStatus, fmi2Real)
NO_STATUS(IntegerStatus, fmi2Integer)
NO_STATUS(StringStatus, fmi2String)

fmi2Status fmi2GetBooleanStatus(fmi2Component c_, const fmi2StatusKind s, fmi2Boolean *value) {
    Instance *c = c_;
    if (s != fmi2Terminated) return no_status(c, "fmi2GetBooleanStatus", s);
    if (!allowed(c, "fmi2GetBooleanStatus", M_STATUS) || !not_null(c, "fmi2GetBooleanStatus", value, "value"))
        return fmi2Error;
    *value = fmi2False; /* the slave never asks the master to stop */
    return fmi2OK;
}
