/* fmi2_loader.c -- the FMUs' binaries/linux64/<model>.so: makes sure Python is in the process,
 * then forwards every FMI 2.0 call to the wrapper (fmi2_python.so, shipped next to this file):
 * the co-simulation and the Model Exchange functions (the wrapper decides which an FMU offers).
 *
 * Why a second library: the wrapper uses the Python C API and is not linked against libpython
 * (a Python host provides the symbols, and must not get a second libpython). A C host has no
 * Python: loading the wrapper there fails at once ("undefined symbol: PyFloat_Type", a data
 * symbol, resolved at load time). This library uses no Python symbol, so it loads anywhere; on
 * the first fmi2Instantiate it loads libpython with RTLD_GLOBAL when the process has none, and
 * only then the wrapper, whose Python symbols then resolve.
 *
 * Which Python: any CPython 3.9 or newer with the GIL. The wrapper and the compiled models use only
 * the stable ABI of 3.9 (abi3), so no version is compiled in here; a Python host's interpreter is
 * checked (Py_GetVersion) and an older one refused with both versions named.
 *
 * Where libpython comes from (the first that loads wins; fmus/common/README.md):
 *   0. the process already has Python (a Python host, or libpython preloaded): it is used if it is
 *      3.9 or newer (a preloaded libpython that is the build's, see 3, starts as the build's python);
 *   1. DMSERVO_LIBPYTHON=<path of libpython3.X.so>, with DMSERVO_PYTHON=<python executable>
 *      naming the interpreter to start as (its venv's packages), if set;
 *   2. DMSERVO_PYTHON=<python executable>: the libpython of its installation;
 *   3. the Python the FMU was built with, recorded by dmservo build in fmi2_python.txt next to
 *      this library (version, executable, libpython, prefix);
 *   4. python3.X (X >= 9) on PATH, then in /usr/local/bin, /usr/bin: the libpython of its installation;
 *   5. libpython3.X.so.1.0 (X >= 9) in /usr/local/lib, /usr/lib/x86_64-linux-gnu, /usr/lib64, /usr/lib.
 * In 4 and 5 the build's version (the record's version=) comes first, then the newest, then the
 * order of the places. An override (1, 2) that does not load is an error, not a reason to try the
 * others. When nothing loads, fmi2Instantiate logs every place searched and what to install, and
 * returns NULL. A library is made global only once it is a libpython of 3.9 or newer (Py_GetVersion).
 *
 * Trust (3-5; the overrides are the user's own choice): the record travels with the FMU to other
 * machines, where its paths may not exist, or may have been created by someone else; and whatever
 * this loader loads, or starts Python as (a venv's pyvenv.cfg and site-packages: any .pth file in
 * it runs), runs with the host's rights. So a path found by the search is used only if it, every
 * folder above it and, through links, every folder and file it leads to are owned by root or by
 * this user and are not writable by group or others, except a folder with the sticky bit (/tmp):
 * the rule fmus.common.cachedir applies to its cache folders. A candidate refused for trust
 * is skipped, and the reason logged at fmi2Warning when another one loads (with the search list
 * when none does).
 *
 * One wrapper per build in a process: every fmi2Instantiate of a fresh extraction loads this
 * library anew, from its own folder; the wrapper, once loaded, stays (RTLD_NODELETE, below). So a
 * wrapper of the same build (DMSERVO_WRAPPER_ID, a digest of its sources and flags, compiled into
 * both libraries) already in the process, from any earlier extraction of any FMU of the build, is
 * used instead of loading this folder's copy: a host that loads FMUs for ever does not map one
 * more wrapper per load.
 *
 * Which interpreter starts: the wrapper starts Python as if it were the chosen executable
 * (Py_SetProgramName), so a virtual environment's python brings its site-packages exactly as
 * when it runs a script; PYTHONHOME and PYTHONPATH, when set, still apply as usual.
 *
 * Build (done by dmservo.build.native.compile_loader):
 *     gcc -O2 -shared -fPIC -std=c99 -Wall -Wextra -Werror -fvisibility=hidden \
 *         -DDMSERVO_WRAPPER_ID='"<id>"' -I<fmpy>/c-code fmi2_loader.c -o fmi2_loader.so -ldl -pthread
 */
#define _GNU_SOURCE /* dladdr, realpath */
#include <dirent.h>
#include <dlfcn.h>
#include <errno.h>
#include <limits.h>
#include <link.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/types.h>
#include <unistd.h>

#include "fmi2Functions.h"

#ifndef DMSERVO_WRAPPER_ID
#error "compile with -DDMSERVO_WRAPPER_ID='\"<id>\"' (dmservo/build/native.py: the wrapper's identity)"
#endif
/* the oldest CPython whose stable ABI the wrapper and the compiled models are built for (3.9) */
#define MIN_MINOR 9
#define MIN_VERSION "3.9"
#define WANTED "CPython " MIN_VERSION " or newer"
#ifndef WRAPPER_FILE /* fmi3_loader.c includes this file with its own wrapper and FMI functions */
#define WRAPPER_FILE "fmi2_python.so"
#define RECORD_FILE "fmi2_python.txt"
#define WRAPPER_ID_SYMBOL "dmservo_fmi2_python_id"
#define START_AS_SYMBOL "dmservo_fmi2_python_start_as"
#endif

#ifndef LOADER_RESOLVE
/* the wrapper's functions, resolved once */
#define FMI2_FUNCTIONS(X)                                                                                         \
    X(SetDebugLogging) X(Instantiate) X(FreeInstance) X(SetupExperiment) X(EnterInitializationMode)                \
    X(ExitInitializationMode) X(Terminate) X(Reset) X(GetReal) X(GetInteger) X(GetBoolean) X(GetString) X(SetReal) \
    X(SetInteger) X(SetBoolean) X(SetString) X(GetFMUstate) X(SetFMUstate) X(FreeFMUstate)                         \
    X(SerializedFMUstateSize) X(SerializeFMUstate) X(DeSerializeFMUstate) X(GetDirectionalDerivative)              \
    X(SetRealInputDerivatives) X(GetRealOutputDerivatives) X(DoStep) X(CancelStep) X(GetStatus) X(GetRealStatus)   \
    X(GetIntegerStatus) X(GetBooleanStatus) X(GetStringStatus) X(EnterEventMode) X(NewDiscreteStates)               \
    X(EnterContinuousTimeMode) X(CompletedIntegratorStep) X(SetTime) X(SetContinuousStates) X(GetDerivatives)       \
    X(GetEventIndicators) X(GetContinuousStates) X(GetNominalsOfContinuousStates)

static struct {
#define FIELD(name) fmi2##name##TYPE *name;
    FMI2_FUNCTIONS(FIELD)
#undef FIELD
} api;
#endif

static pthread_mutex_t load_lock = PTHREAD_MUTEX_INITIALIZER;
static int loaded;            /* the wrapper is loaded and api filled (under load_lock) */
static char failure[8192];    /* why the last attempt failed: what was searched */
static char notes[4096];      /* candidates refused for trust in the last attempt, logged if it succeeded */
static int no_python;         /* the last attempt failed because no usable Python was found */

typedef struct {
    char executable[PATH_MAX], libpython[PATH_MAX], prefix[PATH_MAX];
    int minor; /* the record's version=3.<minor>, else 0 */
} Python;
static char loaded_version[64]; /* the Py_GetVersion of the libpython loaded here, for the log */
static char loaded_from[PATH_MAX + 96]; /* "loaded Python <version> from <libpython> (<how found>)" */

static void add(char *buf, size_t n, const char *fmt, ...) __attribute__((format(printf, 3, 4)));
static void add(char *buf, size_t n, const char *fmt, ...) {
    size_t used = strlen(buf);
    va_list ap;
    if (used + 1 >= n) return;
    va_start(ap, fmt);
    vsnprintf(buf + used, n - used, fmt, ap);
    va_end(ap);
}

static int is_file(const char *p) {
    struct stat st;
    return p && *p && stat(p, &st) == 0 && S_ISREG(st.st_mode);
}

static void set(char *dst, const char *src) { snprintf(dst, PATH_MAX, "%s", src ? src : ""); }

/* The folder of this library (binaries/linux64 of the unpacked FMU), without the slash. */
static int own_folder(char *out) {
    Dl_info info;
    char *slash;
    if (!dladdr((void *)&own_folder, &info) || !info.dli_fname) return 0;
    set(out, info.dli_fname);
    if (!(slash = strrchr(out, '/'))) return 0;
    *slash = '\0';
    return 1;
}

/* Why one folder or file may not be trusted (owned by someone else, writable by group or others
 * without being a sticky folder), or NULL; a link is judged by its owner (lstat). */
static const char *entry_problem(const char *p, char *buf, size_t n) {
    struct stat st;
    uid_t me = getuid();
    if (lstat(p, &st) != 0) {
        snprintf(buf, n, "%s: %s", p, strerror(errno));
        return buf;
    }
    if (st.st_uid != 0 && st.st_uid != me) {
        snprintf(buf, n, "%s is owned by uid %u, neither this user (uid %u) nor root", p, (unsigned)st.st_uid,
                 (unsigned)me);
        return buf;
    }
    if (!S_ISLNK(st.st_mode) && (st.st_mode & (S_IWGRP | S_IWOTH)) && !(S_ISDIR(st.st_mode) && (st.st_mode & S_ISVTX))) {
        snprintf(buf, n, "%s is writable by group or others (mode %o)", p, (unsigned)(st.st_mode & 07777));
        return buf;
    }
    return NULL;
}

/* Why the folders and file along the absolute `path` (as written, not resolved: "/", "/a",
 * "/a/b", ...) may not be trusted, or NULL (the reason in buf). */
static const char *chain_problem(const char *path, char *buf, size_t n) {
    char p[PATH_MAX];
    size_t len, end;
    if (snprintf(p, sizeof p, "%s", path) >= (int)sizeof p || p[0] != '/') {
        snprintf(buf, n, "%s is not an absolute path", path);
        return buf;
    }
    if (entry_problem("/", buf, n)) return buf;
    len = strlen(p);
    for (end = 2; end <= len; end++) {
        char saved;
        const char *why;
        if (end < len && p[end] != '/') continue;
        if (p[end - 1] == '/') continue; /* "//", or a trailing slash: the same folder again */
        saved = p[end];
        p[end] = '\0';
        why = entry_problem(p, buf, n);
        p[end] = saved;
        if (why) return buf;
    }
    return NULL;
}

/* Why `path` may not be used as a Python found by the search (see the file comment), or NULL:
 * the path as written and the path its links resolve to. */
static const char *trust_problem(const char *path, char *buf, size_t n) {
    char real[PATH_MAX];
    if (chain_problem(path, buf, n)) return buf;
    if (!realpath(path, real)) {
        snprintf(buf, n, "%s: %s", path, strerror(errno));
        return buf;
    }
    return strcmp(real, path) ? chain_problem(real, buf, n) : NULL;
}

/* A candidate of the search refused for trust: noted for the log and the search list. */
static void refuse(const char *what, const char *why) {
    add(failure, sizeof failure, "\n  %s: not used: %s", what, why);
    add(notes, sizeof notes, "%snot using %s: %s", notes[0] ? "; " : "", what, why);
}

/* N of the name "<head>3.N<tail>" with N >= MIN_MINOR (python3.12, libpython3.12.so.1.0), else -1:
 * a free-threaded build (python3.13t) or anything else does not match. */
static int minor_of(const char *name, const char *head, const char *tail) {
    size_t h = strlen(head);
    const char *p;
    long n;
    char *end;
    if (strncmp(name, head, h) || strncmp(name + h, "3.", 2)) return -1;
    p = name + h + 2;
    if (*p < '0' || *p > '9') return -1;
    n = strtol(p, &end, 10);
    return (strcmp(end, tail) == 0 && n >= MIN_MINOR && n < 1000) ? (int)n : -1;
}

/* The newest libpython3.N.so.1.0 (N >= MIN_MINOR, or exactly `want` if > 0) in folder, into out. */
static int newest_libpython(const char *folder, int want, char *out) {
    DIR *d = opendir(folder);
    struct dirent *e;
    int best = -1;
    if (!d) return 0;
    while ((e = readdir(d))) {
        int n = minor_of(e->d_name, "libpython", ".so.1.0");
        if (n > best && (want <= 0 || n == want)) {
            char p[PATH_MAX];
            if (snprintf(p, sizeof p, "%s/%s", folder, e->d_name) < (int)sizeof p && is_file(p)) {
                best = n;
                set(out, p);
            }
        }
    }
    closedir(d);
    return best >= 0;
}

/* The libpython of the installation the executable exe belongs to: <prefix>/lib[/<multiarch>|64],
 * of the version its name says (python3.N, links resolved; none for an older or a free-threaded
 * one), else (a name such as python3) the newest there. */
static int libpython_of(const char *exe, Python *py) {
    static const char *const LIBDIRS[] = {"lib", "lib/x86_64-linux-gnu", "lib64"};
    char real[PATH_MAX], folder[PATH_MAX], *slash;
    int want;
    size_t i;
    if (!realpath(exe, real) || !(slash = strrchr(real, '/'))) return 0;
    want = minor_of(slash + 1, "python", "");
    if (want < 0 && !strncmp(slash + 1, "python3.", 8)) return 0; /* python3.8 or older, python3.13t */
    *slash = '\0';                                      /* <prefix>/bin */
    if (!(slash = strrchr(real, '/'))) return 0;
    *slash = '\0';                                      /* <prefix> */
    for (i = 0; i < sizeof LIBDIRS / sizeof *LIBDIRS; i++) {
        if (snprintf(folder, sizeof folder, "%s/%s", real, LIBDIRS[i]) >= (int)sizeof folder) continue;
        if (newest_libpython(folder, want, py->libpython)) {
            set(py->executable, exe);
            set(py->prefix, real);
            return 1;
        }
    }
    py->libpython[0] = '\0';
    return 0;
}

/* Why the version string v (Py_GetVersion) cannot run the FMU, into buf, or NULL: older than 3.9, or
 * a free-threaded build (its objects do not have the layout of the stable ABI the binaries use). */
static const char *version_problem(const char *v, char *buf, size_t n) {
    int major = 0, minor = 0, len = (int)strcspn(v, " ");
    if (len > 20) len = 20;
    if (sscanf(v, "%d.%d", &major, &minor) != 2 || major != 3 || minor < MIN_MINOR) {
        snprintf(buf, n, "Python %.*s, not " WANTED, len, v);
        return buf;
    }
    if (strstr(v, "free-threading")) {
        snprintf(buf, n, "Python %.*s, a free-threaded build: the FMU's binaries need a CPython with the GIL", len, v);
        return buf;
    }
    return NULL;
}

/* dlopen(libpython) locally, checked to be a libpython of this version (a library that is not
 * would otherwise lend its symbols to every later library), then made global; notes the outcome
 * in `failure`. */
static int open_python(const Python *py, const char *what) {
    void *h, *global;
    const char *(*version)(void);
    const char *v;
    char why[160];
    if (!is_file(py->libpython)) {
        add(failure, sizeof failure, "\n  %s: %s: no such file", what, py->libpython);
        return 0;
    }
    if (!(h = dlopen(py->libpython, RTLD_NOW | RTLD_LOCAL))) {
        add(failure, sizeof failure, "\n  %s: %s", what, dlerror());
        return 0;
    }
    *(void **)&version = dlsym(h, "Py_GetVersion");
    if (!version || !dlsym(h, "Py_IsInitialized")) {
        add(failure, sizeof failure, "\n  %s: %s is not a libpython (it has no Py_GetVersion)", what, py->libpython);
        dlclose(h);
        return 0;
    }
    v = version(); /* a static string, safe before Python starts */
    if (version_problem(v, why, sizeof why)) {
        add(failure, sizeof failure, "\n  %s: %s is %s", what, py->libpython, why);
        dlclose(h);
        return 0;
    }
    snprintf(loaded_version, sizeof loaded_version, "%.*s", (int)strcspn(v, " "), v);
    snprintf(loaded_from, sizeof loaded_from, "loaded Python %s from %s (%s)", loaded_version, py->libpython, what);
    global = dlopen(py->libpython, RTLD_NOW | RTLD_GLOBAL | RTLD_NODELETE | RTLD_NOLOAD);
    dlclose(h);
    if (!global) {
        add(failure, sizeof failure, "\n  %s: %s", what, dlerror());
        return 0;
    }
    return 1;
}

/* The first found of `paths` (the executable, libpython, prefix of a candidate) that may not be
 * trusted, with the reason in buf; NULL when all may (a missing one is left to the caller). */
static const char *candidate_problem(const Python *py, char *buf, size_t n) {
    const char *paths[3];
    size_t i;
    struct stat st;
    paths[0] = py->libpython;
    paths[1] = py->executable;
    paths[2] = py->executable[0] && is_file(py->executable) ? "" : py->prefix; /* the home, without an executable */
    for (i = 0; i < 3; i++)
        if (paths[i][0] && stat(paths[i], &st) == 0 && trust_problem(paths[i], buf, n)) return buf;
    return NULL;
}

/* fmi2_python.txt: "key=value" lines written by dmservo build (dmservo/build/fmu.py). */
static int read_record(const char *folder, Python *py) {
    char file[PATH_MAX], line[PATH_MAX + 32];
    FILE *f;
    snprintf(file, sizeof file, "%s/%s", folder, RECORD_FILE);
    if (!(f = fopen(file, "r"))) {
        add(failure, sizeof failure, "\n  the Python the FMU was built with: %s: %s", file, strerror(errno));
        return 0;
    }
    while (fgets(line, sizeof line, f)) {
        char *eq = strchr(line, '='), *end = line + strlen(line);
        while (end > line && (end[-1] == '\n' || end[-1] == '\r')) *--end = '\0';
        if (line[0] == '#' || !eq) continue;
        *eq++ = '\0';
        if (!strcmp(line, "executable")) set(py->executable, eq);
        else if (!strcmp(line, "libpython")) set(py->libpython, eq);
        else if (!strcmp(line, "prefix")) set(py->prefix, eq);
        else if (!strcmp(line, "version")) py->minor = minor_of(eq, "", "") > 0 ? minor_of(eq, "", "") : 0;
    }
    fclose(f);
    return 1;
}

/* Candidates of the search's steps 4 and 5: the files python3.N (or libpython3.N.so.1.0) in the
 * folders, in the order they are tried: the build's version first, then the newest, then the
 * folders' order. */
#define MAX_CANDIDATES 64
typedef struct {
    int minor, order;
    char path[PATH_MAX];
} Candidate;

static int candidate_order(const void *a_, const void *b_, void *build_) {
    const Candidate *a = a_, *b = b_;
    int build = *(const int *)build_;
    if ((a->minor == build) != (b->minor == build)) return a->minor == build ? -1 : 1;
    if (a->minor != b->minor) return b->minor - a->minor;
    return a->order - b->order;
}

/* Sorts with candidate_order (an insertion sort: a few dozen at most; qsort_r is not C99). */
static void sort_candidates(Candidate *c, size_t n, int build) {
    size_t i, j;
    for (i = 1; i < n; i++) {
        Candidate t = c[i];
        for (j = i; j > 0 && candidate_order(&c[j - 1], &t, &build) > 0; j--) c[j] = c[j - 1];
        c[j] = t;
    }
}

static size_t collect(const char *folder, const char *head, const char *tail, Candidate *out, size_t n) {
    DIR *d = opendir(*folder ? folder : ".");
    struct dirent *e;
    if (!d) return n;
    while ((e = readdir(d)) && n < MAX_CANDIDATES) {
        int minor = minor_of(e->d_name, head, tail);
        if (minor < 0 || snprintf(out[n].path, PATH_MAX, "%s/%s", *folder ? folder : ".", e->d_name) >= PATH_MAX)
            continue;
        out[n].minor = minor;
        out[n].order = (int)n;
        n++;
    }
    closedir(d);
    return n;
}

/* The search of the file comment; fills py->executable/prefix (may stay empty) on success. */
static int find_python(const char *folder, Python *py) {
    static const char *const FIXED_BIN[] = {"/usr/local/bin", "/usr/bin"};
    static const char *const FIXED_LIB[] = {"/usr/local/lib", "/usr/lib/x86_64-linux-gnu", "/usr/lib64", "/usr/lib"};
    const char *lib = getenv("DMSERVO_LIBPYTHON"), *exe = getenv("DMSERVO_PYTHON"), *path = getenv("PATH");
    static Candidate found[MAX_CANDIDATES]; /* under load_lock */
    size_t i, n = 0;
    int build = 0;
    memset(py, 0, sizeof *py);
    if (lib && *lib) {
        set(py->libpython, lib);
        set(py->executable, exe);
        return open_python(py, "DMSERVO_LIBPYTHON");
    }
    add(failure, sizeof failure, "\n  DMSERVO_LIBPYTHON: not set");
    if (exe && *exe) {
        if (!libpython_of(exe, py)) {
            add(failure, sizeof failure, "\n  DMSERVO_PYTHON=%s: no libpython3.X.so.1.0 (X >= %d) in its installation's "
                "lib folder", exe, MIN_MINOR);
            return 0;
        }
        return open_python(py, "DMSERVO_PYTHON");
    }
    add(failure, sizeof failure, "\n  DMSERVO_PYTHON: not set");
    if (read_record(folder, py)) {
        char why[PATH_MAX + 128], what[PATH_MAX + 64];
        build = py->minor;
        snprintf(what, sizeof what, "the Python the FMU was built with (%s)", py->executable[0] ? py->executable : py->libpython);
        if (candidate_problem(py, why, sizeof why)) {
            refuse(what, why);
        } else if (open_python(py, "the Python the FMU was built with")) {
            if (!is_file(py->executable)) py->executable[0] = '\0'; /* moved: start from its prefix */
            return 1;
        }
        memset(py, 0, sizeof *py);
    }
    /* python3.X on PATH, then the usual bin folders */
    {
        char *dirs = strdup(path ? path : ""), *save = NULL, *d;
        for (d = dirs ? strtok_r(dirs, ":", &save) : NULL; d; d = strtok_r(NULL, ":", &save))
            n = collect(d, "python", "", found, n);
        free(dirs);
        for (i = 0; i < sizeof FIXED_BIN / sizeof *FIXED_BIN; i++) n = collect(FIXED_BIN[i], "python", "", found, n);
        sort_candidates(found, n, build);
        for (i = 0; i < n; i++) {
            char why[PATH_MAX + 128], abs[PATH_MAX];
            const char *candidate = found[i].path;
            memset(py, 0, sizeof *py);
            if (access(candidate, X_OK) != 0 || !libpython_of(candidate, py)) continue; /* a pyenv shim: a script */
            /* a relative PATH entry is judged where it leads from here */
            if (candidate[0] != '/' && realpath(candidate, abs)) set(py->executable, abs);
            if (candidate_problem(py, why, sizeof why)) refuse(candidate, why);
            else if (open_python(py, candidate)) return 1;
        }
        add(failure, sizeof failure, "\n  python3.X (X >= %d) on PATH, in %s, %s: none with a libpython3.X.so.1.0 in its "
            "installation", MIN_MINOR, FIXED_BIN[0], FIXED_BIN[1]);
    }
    for (n = 0, i = 0; i < sizeof FIXED_LIB / sizeof *FIXED_LIB; i++) n = collect(FIXED_LIB[i], "libpython", ".so.1.0", found, n);
    sort_candidates(found, n, build);
    for (i = 0; i < n; i++) {
        char why[PATH_MAX + 128];
        memset(py, 0, sizeof *py);
        set(py->libpython, found[i].path);
        if (!is_file(py->libpython)) continue;
        if (candidate_problem(py, why, sizeof why)) refuse(py->libpython, why);
        else if (open_python(py, "a usual place")) return 1;
    }
    add(failure, sizeof failure, "\n  %s, %s, %s, %s: no libpython3.X.so.1.0 (X >= %d)%s", FIXED_LIB[0], FIXED_LIB[1],
        FIXED_LIB[2], FIXED_LIB[3], MIN_MINOR, n ? " that loads" : "");
    memset(py, 0, sizeof *py);
    return 0;
}

/* dl_iterate_phdr's callback: the names of the loaded objects that are some FMU's wrapper. */
typedef struct {
    char **names;
    size_t n, cap;
} Names;

static int collect_wrapper(struct dl_phdr_info *info, size_t size, void *data) {
    Names *found = data;
    const char *name = info->dlpi_name;
    size_t len = name ? strlen(name) : 0, tail = strlen("/" WRAPPER_FILE);
    (void)size;
    if (len <= tail || strcmp(name + len - tail, "/" WRAPPER_FILE)) return 0;
    if (found->n == found->cap) {
        size_t cap = found->cap ? 2 * found->cap : 8;
        char **more = realloc(found->names, cap * sizeof *more);
        if (!more) return 1;
        found->names = more;
        found->cap = cap;
    }
    if ((found->names[found->n] = strdup(name))) found->n++;
    return 0;
}

/* A wrapper of this build already loaded in the process (by an earlier extraction of this or
 * another FMU of the build; its file may be gone: dlopen finds a loaded object by name first), as
 * a new handle, or NULL. Only one whose dmservo_fmi2_python_id is this loader's is taken. */
static void *loaded_wrapper(void) {
    Names found = {NULL, 0, 0};
    void *h = NULL;
    size_t i;
    dl_iterate_phdr(collect_wrapper, &found); /* names only: no dlopen inside the iteration */
    for (i = 0; i < found.n; i++) {
        if (!h) {
            void *candidate = dlopen(found.names[i], RTLD_NOW | RTLD_LOCAL | RTLD_NOLOAD);
            const char *id = candidate ? (const char *)dlsym(candidate, WRAPPER_ID_SYMBOL) : NULL;
            if (id && !strcmp(id, DMSERVO_WRAPPER_ID)) h = candidate;
            else if (candidate) dlclose(candidate);
        }
        free(found.names[i]);
    }
    free(found.names);
    dlerror(); /* a failed dlsym above is no error of this load */
    return h;
}

/* The process already has a libpython (a Python host, or one preloaded): is it one the FMU runs in?
 * If not, `failure` says which it is and which the FMU needs. */
static int python_in_process_fits(void) {
    const char *(*version)(void);
    char why[160];
    *(void **)&version = dlsym(RTLD_DEFAULT, "Py_GetVersion");
    if (!version) return 1; /* Py_IsInitialized without Py_GetVersion: no libpython; the wrapper will say */
    if (!version_problem(version(), why, sizeof why)) return 1;
    snprintf(failure, sizeof failure, "this FMU runs its model in the Python of the importing process, which is %s "
             "(the FMU's binaries use the stable ABI of CPython 3.9): run it from a Python 3.9 or newer", why);
    return 0;
}

/* Loads Python if needed, then the wrapper; 1 on success, else 0 with `failure` filled (and
 * `no_python` set when no usable Python was found). */
static int load(void) {
    char folder[PATH_MAX], wrapper[PATH_MAX];
    Python py;
    void *h;
    int started_here = 0;
    int (*is_initialized)(void);
    void (*start_as)(const char *, const char *);
    failure[0] = '\0';
    notes[0] = '\0';
    loaded_version[0] = '\0';
    no_python = 0;
    if (!own_folder(folder)) {
        snprintf(failure, sizeof failure, "cannot tell the folder of the FMU's binary (dladdr failed)");
        return 0;
    }
    memset(&py, 0, sizeof py);
    if (!(is_initialized = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_IsInitialized"))) {
        /* a C host: no Python in the process yet */
        if (!find_python(folder, &py)) {
            no_python = 1;
            return 0;
        }
        started_here = 1;
    } else if (!python_in_process_fits()) {
        return 0;
    } else if (!is_initialized()) {
        /* libpython preloaded into a C host: if it is the one the FMU was built with, start as
         * that build's python (its venv's packages) instead of a bare interpreter */
        Dl_info info;
        char loaded_lib[PATH_MAX], recorded_lib[PATH_MAX], why[PATH_MAX + 128];
        Python rec;
        memset(&rec, 0, sizeof rec);
        if (dladdr((void *)is_initialized, &info) && info.dli_fname && realpath(info.dli_fname, loaded_lib)
            && read_record(folder, &rec) && realpath(rec.libpython, recorded_lib) && !strcmp(loaded_lib, recorded_lib)
            && is_file(rec.executable)) {
            if (candidate_problem(&rec, why, sizeof why)) {
                refuse("the Python the FMU was built with", why);
            } else {
                py = rec;
                started_here = 1;
            }
        }
        failure[0] = '\0';
    }
    if (snprintf(wrapper, sizeof wrapper, "%s/%s", folder, WRAPPER_FILE) >= (int)sizeof wrapper) {
        snprintf(failure, sizeof failure, "the FMU's folder %s is too long a path", folder);
        return 0;
    }
    /* RTLD_NODELETE: Python keeps pointers into the wrapper (its objects' code) after a dlclose */
    if (!(h = loaded_wrapper()) && !(h = dlopen(wrapper, RTLD_NOW | RTLD_LOCAL | RTLD_NODELETE))) {
        const char *err = dlerror();
        int oom = errno == ENOMEM || (err && strstr(err, "Cannot allocate memory"));
        failure[0] = '\0';
        add(failure, sizeof failure, "cannot load the FMU's Python wrapper %s: %s%s%s%s", wrapper,
                 err ? err : "unknown error",
                 oom ? " (the process is out of memory, or of memory mappings: see vm.max_map_count)" : "",
                 started_here ? "; Python was loaded from " : "", started_here ? py.libpython : "");
        return 0;
    }
#ifdef LOADER_RESOLVE
    if (!LOADER_RESOLVE(h, wrapper)) return 0;
#else
#define RESOLVE(name)                                                                               \
    if (!(api.name = (fmi2##name##TYPE *)dlsym(h, "fmi2" #name))) {                                 \
        snprintf(failure, sizeof failure, "the wrapper %s lacks fmi2" #name, wrapper);              \
        return 0;                                                                                   \
    }
    FMI2_FUNCTIONS(RESOLVE)
#undef RESOLVE
#endif
    if (started_here) {
        *(void **)&start_as = dlsym(h, START_AS_SYMBOL);
        if (!start_as) {
            snprintf(failure, sizeof failure, "the wrapper %s lacks " START_AS_SYMBOL, wrapper);
            return 0;
        }
        start_as(py.executable, py.prefix);
    }
    return 1;
}

#ifndef LOADER_RESOLVE
/* ---------------------------------------------------------------------------------------------
 * the FMI 2.0 functions
 * ------------------------------------------------------------------------------------------- */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    int ok, first = 0, searched;
    char skipped[sizeof notes], why[sizeof failure], started[PATH_MAX + 128];
    const char *name = instanceName ? instanceName : "";
    int logs = functions && functions->logger;
    pthread_mutex_lock(&load_lock);
    if (!(ok = loaded)) ok = loaded = first = load();
    snprintf(skipped, sizeof skipped, "%s", first ? notes : "");
    snprintf(started, sizeof started, "%s", first && loaded_version[0] ? loaded_from : "");
    snprintf(why, sizeof why, "%s", ok ? "" : failure);
    searched = no_python;
    pthread_mutex_unlock(&load_lock);
    if (!ok) {
        if (!logs) return NULL;
        if (searched)
            functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError",
                              "%s%s%s", "fmi2Instantiate: this FMU runs its model in Python inside the importing "
                              "process, and no usable Python (" WANTED ", with its shared library) was found. "
                              "Searched:",
                              why,
                              "\nInstall a Python " MIN_VERSION " or newer with its shared library (Debian: apt-get "
                              "install libpython3.X for the python3.X installed, e.g. libpython3.11; a source or pyenv "
                              "build: configure --enable-shared; the FMU brings every package it needs), or set "
                              "DMSERVO_PYTHON to such a python executable (DMSERVO_LIBPYTHON to its libpython if it "
                              "lives elsewhere).");
        else
            functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError",
                              "fmi2Instantiate: %s", why);
        return NULL;
    }
    if (started[0] && logs && loggingOn) /* which Python a C host now runs */
        functions->logger(functions->componentEnvironment, name, fmi2OK, "logAll", "fmi2Instantiate: %s", started);
    if (skipped[0] && logs) /* a candidate refused for trust: the host hears why another was used */
        functions->logger(functions->componentEnvironment, name, fmi2Warning, "logStatusWarning",
                          "fmi2Instantiate: %s", skipped);
    return api.Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, functions, visible, loggingOn);
}

/* Every other call needs an instance, which only the wrapper makes: before a successful
 * fmi2Instantiate api is empty and the call is an error (there is nothing to log it to). */
#define CALL(name, ...) return api.name ? api.name(__VA_ARGS__) : fmi2Error

void fmi2FreeInstance(fmi2Component c) {
    if (api.FreeInstance) api.FreeInstance(c);
}
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    CALL(SetDebugLogging, c, on, n, cat);
}
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real start, fmi2Boolean stopDef,
                               fmi2Real stop) {
    CALL(SetupExperiment, c, tolDef, tol, start, stopDef, stop);
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { CALL(EnterInitializationMode, c); }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { CALL(ExitInitializationMode, c); }
fmi2Status fmi2Terminate(fmi2Component c) { CALL(Terminate, c); }
fmi2Status fmi2Reset(fmi2Component c) { CALL(Reset, c); }

#define ACCESSORS(T)                                                                                        \
    fmi2Status fmi2Get##T(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2##T v[]) {          \
        CALL(Get##T, c, vr, n, v);                                                                          \
    }                                                                                                       \
    fmi2Status fmi2Set##T(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2##T v[]) {    \
        CALL(Set##T, c, vr, n, v);                                                                          \
    }
ACCESSORS(Real)
ACCESSORS(Integer)
ACCESSORS(Boolean)
ACCESSORS(String)

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { CALL(GetFMUstate, c, s); }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { CALL(SetFMUstate, c, s); }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { CALL(FreeFMUstate, c, s); }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) {
    CALL(SerializedFMUstateSize, c, s, n);
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    CALL(SerializeFMUstate, c, s, b, n);
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) {
    CALL(DeSerializeFMUstate, c, b, n, s);
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference k[], size_t nk, const fmi2Real dk[], fmi2Real du[]) {
    CALL(GetDirectionalDerivative, c, u, nu, k, nk, dk, du);
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real v[]) {
    CALL(SetRealInputDerivatives, c, vr, n, order, v);
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real v[]) {
    CALL(GetRealOutputDerivatives, c, vr, n, order, v);
}
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) { CALL(DoStep, c, t, h, noSetPrior); }
fmi2Status fmi2CancelStep(fmi2Component c) { CALL(CancelStep, c); }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) { CALL(GetStatus, c, s, v); }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) { CALL(GetRealStatus, c, s, v); }
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) {
    CALL(GetIntegerStatus, c, s, v);
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    CALL(GetBooleanStatus, c, s, v);
}
/* Model Exchange */
fmi2Status fmi2EnterEventMode(fmi2Component c) { CALL(EnterEventMode, c); }
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) { CALL(NewDiscreteStates, c, info); }
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { CALL(EnterContinuousTimeMode, c); }
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetPrior, fmi2Boolean *enterEventMode,
                                       fmi2Boolean *terminate) {
    CALL(CompletedIntegratorStep, c, noSetPrior, enterEventMode, terminate);
}
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { CALL(SetTime, c, t); }
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t n) { CALL(SetContinuousStates, c, x, n); }
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t n) { CALL(GetDerivatives, c, dx, n); }
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t n) { CALL(GetEventIndicators, c, z, n); }
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t n) { CALL(GetContinuousStates, c, x, n); }
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t n) {
    CALL(GetNominalsOfContinuousStates, c, x, n);
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) {
    CALL(GetStringStatus, c, s, v);
}
#endif /* LOADER_RESOLVE */
