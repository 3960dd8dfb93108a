/* python_start.h -- starting CPython from an FMU's wrapper, with the stable ABI only: shared by
 * fmi2_python.c and fmi3_python.c (included after <Python.h>, with Py_LIMITED_API 0x03090000).
 *
 * The limited API has no PyConfig. Py_InitializeEx(0) is its start: it reads the environment
 * (PYTHONHOME, PYTHONPATH) as python does and leaves the signal handlers the host's. It cannot
 * report a failure (it ends the process), so what would make it fail is checked first. As the
 * executable to start as, Py_SetProgramName with its absolute path: Python derives sys.executable,
 * its prefix and, for a venv, pyvenv.cfg and its site-packages from it as when that python runs a
 * script; as home (no executable, PYTHONHOME unset), Py_SetPythonHome. Both are deprecated since
 * 3.11 and may leave the headers, but every libpython of the stable ABI exports them
 * (Misc/stable_abi.toml: added 3.2), so they are looked up at run time. */
#ifndef DMSERVO_PYTHON_START_H
#define DMSERVO_PYTHON_START_H

#include <dlfcn.h>
#include <limits.h>
#include <stdio.h>
#include <string.h>
#include <unistd.h>
#include <wchar.h>

typedef void set_wide_fn(const wchar_t *);

/* One of the two start-up settings, or NULL when the running libpython has none. */
static set_wide_fn *start_setting(const char *name) {
    set_wide_fn *f;
    *(void **)&f = dlsym(RTLD_DEFAULT, name);
    return f;
}

/* Why this libpython cannot run the FMU (older than 3.9, the oldest stable ABI the wrapper and the
 * compiled models are built for; or free-threaded, which has another object layout), or NULL. The
 * loader checks the same before it loads the wrapper; this covers a host that loads the wrapper
 * itself. */
static const char *python_version_problem(char *buf, size_t n) {
    const char *v = Py_GetVersion();
    int major = 0, minor = 0, len = (int)strcspn(v, " ");
    if (len > 20) len = 20;
    if (sscanf(v, "%d.%d", &major, &minor) != 2 || major != 3 || minor < 9) {
        snprintf(buf, n, "the process's Python is %.*s: the FMU needs CPython 3.9 or newer", len, v);
        return buf;
    }
    if (strstr(v, "free-threading")) {
        snprintf(buf, n, "the process's Python %.*s is a free-threaded build, whose objects the stable ABI "
                 "(abi3) of the FMU's binaries does not fit: use a CPython 3.9 or newer with the GIL", len, v);
        return buf;
    }
    return NULL;
}

/* Why Python would not start with the PYTHONHOME set (no standard library there), or NULL. */
static const char *home_problem(char *buf, size_t n) {
    const char *env = getenv("PYTHONHOME");
    char stdlib[PATH_MAX];
    size_t len;
    int major = 0, minor = 0;
    if (!env || !*env || sscanf(Py_GetVersion(), "%d.%d", &major, &minor) != 2) return NULL;
    len = strcspn(env, ":"); /* PYTHONHOME=prefix[:exec_prefix] */
    snprintf(stdlib, sizeof stdlib, "%.*s/lib/python%d.%d/encodings/__init__.py", (int)(len < 3000 ? len : 3000), env,
             major, minor);
    if (access(stdlib, R_OK) == 0) return NULL;
    snprintf(buf, n, "Python %d.%d cannot start with PYTHONHOME=%.100s: its standard library is not there (no %.100s)",
             major, minor, env, stdlib);
    return buf;
}

/* Starts Python if it is not running, as `executable` (else with `home` as its home; either may be
 * empty), and drops the GIL. NULL on success, else why not (in buf). The caller serialises calls. */
static const char *start_python(const char *executable, const char *home, char *buf, size_t n) {
    static wchar_t *program, *home_w; /* Python keeps the pointers: never freed */
    const char *setting, *value, *why;
    set_wide_fn *set;
    wchar_t **slot;
    if ((why = python_version_problem(buf, n))) return why;
    if (Py_IsInitialized()) return NULL;
    setting = executable[0] ? "Py_SetProgramName" : (home[0] && !getenv("PYTHONHOME")) ? "Py_SetPythonHome" : NULL;
    value = executable[0] ? executable : home;
    set = setting ? start_setting(setting) : NULL;
    slot = executable[0] ? &program : &home_w;
    if ((why = home_problem(buf, n))) return why;
    if (setting && !set) {
        snprintf(buf, n, "Python %.20s has no %s, needed to start it as %.300s", Py_GetVersion(), setting, value);
        return buf;
    }
    if (setting && !*slot && !(*slot = Py_DecodeLocale(value, NULL))) {
        snprintf(buf, n, "cannot decode the path %.300s to start Python with", value);
        return buf;
    }
    if (set) set(*slot);
    Py_InitializeEx(0);
    PyEval_SaveThread();
    return NULL;
}

#endif
