/*
 * python_slave.c -- the core of the FMU binaries (FMI 2.0: fmi2_python.c, FMI
 * 3.0: fmi3_python.c) whose model is a Python class (pythonfmu's Fmi2Slave
 * contract), written in plain C; the ABI layers only translate types and
 * call the ws_* functions of python_slave.h.
 *
 * Drop-in replacement for pythonfmu 0.7.0's libpythonfmu-export.so, fixing:
 *   1. no dependency on libpython (the stock .so has undefined Python symbols
 *      and no DT_NEEDED, so a C host's dlopen fails with
 *      "undefined symbol: _Py_NoneStruct");
 *   2. a host that dlopens the FMU with RTLD_LOCAL: we dlopen libpython
 *      ourselves with RTLD_GLOBAL, so C extension modules (math, numpy...)
 *      can resolve the interpreter's symbols;
 *   3. per-call thread-state churn: every host thread gets one Python thread
 *      state that is kept alive, so PyGILState_Ensure/Release per FMI call is
 *      cheap (compile with -DWORM_NO_TSTATE_CACHE to get the old behaviour,
 *      for comparison only).
 *
 * No Python headers are used and nothing is linked against libpython: every
 * C-API function comes from dlsym and only stable-ABI functions are used, so
 * one compiled .so works with any CPython >= 3.8 found at run time.
 *
 * Finding Python (first instantiation, under a mutex):
 *   a. Py_IsInitialized visible via dlsym(RTLD_DEFAULT) and true: the host is
 *      a Python process (fmpy, ...) -> use that interpreter.
 *   b. otherwise load a shared libpython with RTLD_NOW|RTLD_GLOBAL, from
 *        $WORM_FMU_LIBPYTHON                      (path of libpython3.x.so), else
 *        asking $WORM_FMU_PYTHON, else `python3` on PATH, for sysconfig's
 *        LIBDIR/INSTSONAME/LDLIBRARY and sys.base_prefix, else
 *        the sonames libpython3.13.so.1.0 ... libpython3.8.so.1.0.
 *      PYTHONHOME is set to the discovered home (only if unset) for
 *      Py_InitializeEx(0) and removed again afterwards; then the GIL is
 *      released with PyEval_SaveThread().
 *
 * Build:  cc -shared -fPIC -O2 -fvisibility=hidden -Wl,-Bsymbolic \
 *            -o <modelIdentifier>.so python_slave.c fmi2_python.c -ldl -lpthread
 *        (fmi3_python.c instead of fmi2_python.c for FMI 3.0)
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <limits.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/types.h>
#include <unistd.h>

#include <stdbool.h>

#include "python_slave.h"

#define EXPORT __attribute__((visibility("default")))
#define LIKELY(x) __builtin_expect(!!(x), 1)
#define UNLIKELY(x) __builtin_expect(!!(x), 0)

#ifndef PATH_MAX
#define PATH_MAX 4096
#endif

/* ------------------------------------------------------------------------ */
/* Opaque Python C-API, resolved at run time                                 */
/* ------------------------------------------------------------------------ */

typedef struct _object PyObject;
typedef struct _ts PyThreadState;
typedef ssize_t Py_ssize_t;
typedef enum { PyGILState_LOCKED, PyGILState_UNLOCKED } PyGILState_STATE;

static struct {
    int (*IsInitialized)(void);
    void (*InitializeEx)(int);
    const char *(*GetVersion)(void);
    PyThreadState *(*EvalSaveThread)(void);
    PyGILState_STATE (*GILEnsure)(void);
    void (*GILRelease)(PyGILState_STATE);
    PyThreadState *(*GILThisThread)(void);
    PyObject *(*ImportModule)(const char *);
    PyObject *(*GetAttrString)(PyObject *, const char *);
    int (*HasAttrString)(PyObject *, const char *);
    PyObject *(*Call)(PyObject *, PyObject *, PyObject *);
    PyObject *(*CallObject)(PyObject *, PyObject *);
    PyObject *(*ObjectStr)(PyObject *);
    PyObject *(*ObjectDir)(PyObject *);
    int (*IsInstance)(PyObject *, PyObject *);
    int (*IsSubclass)(PyObject *, PyObject *);
    int (*IsTrue)(PyObject *);
    PyObject *(*TupleNew)(Py_ssize_t);
    int (*TupleSetItem)(PyObject *, Py_ssize_t, PyObject *);
    Py_ssize_t (*TupleSize)(PyObject *);
    PyObject *(*ListNew)(Py_ssize_t);
    int (*ListSetItem)(PyObject *, Py_ssize_t, PyObject *);
    PyObject *(*ListGetItem)(PyObject *, Py_ssize_t);
    Py_ssize_t (*ListSize)(PyObject *);
    int (*ListInsert)(PyObject *, Py_ssize_t, PyObject *);
    Py_ssize_t (*SeqSize)(PyObject *);
    PyObject *(*SeqGetItem)(PyObject *, Py_ssize_t);
    int (*SeqContains)(PyObject *, PyObject *);
    Py_ssize_t (*SeqIndex)(PyObject *, PyObject *);
    int (*SeqDelItem)(PyObject *, Py_ssize_t);
    PyObject *(*LongFromLong)(long);
    long (*LongAsLong)(PyObject *);
    PyObject *(*FloatFromDouble)(double);
    double (*FloatAsDouble)(PyObject *);
    PyObject *(*BoolFromLong)(long);
    PyObject *(*UnicodeFromString)(const char *);
    PyObject *(*UnicodeInternFromString)(const char *);
    PyObject *(*GetAttr)(PyObject *, PyObject *);
    PyObject *(*UnicodeDecodeFS)(const char *);
    PyObject *(*UnicodeAsUTF8String)(PyObject *);
    PyObject *(*BytesFromStringAndSize)(const char *, Py_ssize_t);
    char *(*BytesAsString)(PyObject *);
    Py_ssize_t (*BytesSize)(PyObject *);
    PyObject *(*DictNew)(void);
    int (*DictSetItemString)(PyObject *, const char *, PyObject *);
    PyObject *(*DictGetItemString)(PyObject *, const char *);
    int (*DictDelItemString)(PyObject *, const char *);
    PyObject *(*ErrOccurred)(void);
    void (*ErrFetch)(PyObject **, PyObject **, PyObject **);
    void (*ErrNormalize)(PyObject **, PyObject **, PyObject **);
    void (*ErrClear)(void);
    void (*IncRef)(PyObject *);
    void (*DecRef)(PyObject *);
    PyObject *(*SysGetObject)(const char *);
    int (*SysSetObject)(const char *, PyObject *);
    PyObject *None;
} py;

static const struct {
    size_t offset;
    const char *name;
} py_symbols[] = {
#define S(field, name) {offsetof(__typeof__(py), field), name}
    S(IsInitialized, "Py_IsInitialized"),
    S(InitializeEx, "Py_InitializeEx"),
    S(GetVersion, "Py_GetVersion"),
    S(EvalSaveThread, "PyEval_SaveThread"),
    S(GILEnsure, "PyGILState_Ensure"),
    S(GILRelease, "PyGILState_Release"),
    S(GILThisThread, "PyGILState_GetThisThreadState"),
    S(ImportModule, "PyImport_ImportModule"),
    S(GetAttrString, "PyObject_GetAttrString"),
    S(HasAttrString, "PyObject_HasAttrString"),
    S(Call, "PyObject_Call"),
    S(CallObject, "PyObject_CallObject"),
    S(ObjectStr, "PyObject_Str"),
    S(ObjectDir, "PyObject_Dir"),
    S(IsInstance, "PyObject_IsInstance"),
    S(IsSubclass, "PyObject_IsSubclass"),
    S(IsTrue, "PyObject_IsTrue"),
    S(TupleNew, "PyTuple_New"),
    S(TupleSetItem, "PyTuple_SetItem"),
    S(TupleSize, "PyTuple_Size"),
    S(ListNew, "PyList_New"),
    S(ListSetItem, "PyList_SetItem"),
    S(ListGetItem, "PyList_GetItem"),
    S(ListSize, "PyList_Size"),
    S(ListInsert, "PyList_Insert"),
    S(SeqSize, "PySequence_Size"),
    S(SeqGetItem, "PySequence_GetItem"),
    S(SeqContains, "PySequence_Contains"),
    S(SeqIndex, "PySequence_Index"),
    S(SeqDelItem, "PySequence_DelItem"),
    S(LongFromLong, "PyLong_FromLong"),
    S(LongAsLong, "PyLong_AsLong"),
    S(FloatFromDouble, "PyFloat_FromDouble"),
    S(FloatAsDouble, "PyFloat_AsDouble"),
    S(BoolFromLong, "PyBool_FromLong"),
    S(UnicodeFromString, "PyUnicode_FromString"),
    S(UnicodeInternFromString, "PyUnicode_InternFromString"),
    S(GetAttr, "PyObject_GetAttr"),
    S(UnicodeDecodeFS, "PyUnicode_DecodeFSDefault"),
    S(UnicodeAsUTF8String, "PyUnicode_AsUTF8String"),
    S(BytesFromStringAndSize, "PyBytes_FromStringAndSize"),
    S(BytesAsString, "PyBytes_AsString"),
    S(BytesSize, "PyBytes_Size"),
    S(DictNew, "PyDict_New"),
    S(DictSetItemString, "PyDict_SetItemString"),
    S(DictGetItemString, "PyDict_GetItemString"),
    S(DictDelItemString, "PyDict_DelItemString"),
    S(ErrOccurred, "PyErr_Occurred"),
    S(ErrFetch, "PyErr_Fetch"),
    S(ErrNormalize, "PyErr_NormalizeException"),
    S(ErrClear, "PyErr_Clear"),
    S(IncRef, "Py_IncRef"),
    S(DecRef, "Py_DecRef"),
    S(SysGetObject, "PySys_GetObject"),
    S(SysSetObject, "PySys_SetObject"),
    S(None, "_Py_NoneStruct"),
#undef S
};

/* Safe decref of a possibly-NULL object. */
static inline void xdecref(PyObject *o) {
    if (o) py.DecRef(o);
}

/* ------------------------------------------------------------------------ */
/* Logging                                                                   */
/* ------------------------------------------------------------------------ */

static const char *status_category(wsStatus s) {
    switch (s) {
    case wsWarning: return "logStatusWarning";
    case wsDiscard: return "logStatusDiscard";
    case wsError: return "logStatusError";
    case wsFatal: return "logStatusFatal";
    default: return "logAll";
    }
}

/* Hand one finished message to the host's logger (the ABI layer adapts it).
 * Without a logger, errors go to stderr if `fallback` is set. */
static void emit(const wsLogger *lg, const char *name, wsStatus st,
                 const char *cat, const char *msg, int fallback) {
    if (!msg) msg = "";
    if (!cat) cat = status_category(st);
    if (lg && lg->fn) {
        lg->fn(lg->env, name ? name : "", st, cat, msg);
    } else if (fallback && st >= wsWarning) {
        fprintf(stderr, "[%s] %s: %s\n", ws_abi.tag, name ? name : "", msg);
    }
}

static void vemitf(const wsLogger *cb, const char *name, wsStatus st,
                   const char *cat, int fallback, const char *fmt, va_list ap) {
    char small[1024];
    va_list ap2;
    va_copy(ap2, ap);
    int n = vsnprintf(small, sizeof small, fmt, ap);
    if (n < 0) {
        va_end(ap2);
        return;
    }
    if ((size_t)n < sizeof small) {
        emit(cb, name, st, cat, small, fallback);
    } else {
        char *big = malloc((size_t)n + 1);
        if (big) {
            vsnprintf(big, (size_t)n + 1, fmt, ap2);
            emit(cb, name, st, cat, big, fallback);
            free(big);
        }
    }
    va_end(ap2);
}

/* ------------------------------------------------------------------------ */
/* Instance                                                                  */
/* ------------------------------------------------------------------------ */

enum {
    M_DO_STEP,
    M_GET_REAL,
    M_SET_REAL,
    M_GET_INTEGER,
    M_SET_INTEGER,
    M_GET_BOOLEAN,
    M_SET_BOOLEAN,
    M_GET_STRING,
    M_SET_STRING,
    M_SETUP,
    M_ENTER_INIT,
    M_EXIT_INIT,
    M_TERMINATE,
    M_RESET,
    M_GET_STATE,
    M_SET_STATE,
    M_STATE_TO_BYTES,
    M_STATE_FROM_BYTES,
    M_LOG_QUEUE,
    M_COUNT
};

static const char *const method_names[M_COUNT] = {
    "do_step", "get_real", "set_real", "get_integer", "set_integer",
    "get_boolean", "set_boolean", "get_string", "set_string",
    "setup_experiment", "enter_initialization_mode", "exit_initialization_mode",
    "terminate", "reset", "_get_fmu_state", "_set_fmu_state",
    "_fmu_state_to_bytes", "_fmu_state_from_bytes", "_get_log_queue",
};

typedef struct wsInst {
    char *name;
    char *resources; /* decoded file-system path of the resources folder */
    wsLogger cb;
    void *abi_data;  /* the ABI layer's copy of the host's callbacks (cb.env may point into it) */
    int logging_on;
    int visible;
    PyObject *cls;
    PyObject *obj;
    PyObject *m[M_COUNT]; /* bound methods, fetched once (NULL if missing) */
    int queue_attr;       /* _get_log_queue is pythonfmu's: read .log_queue */
    char *strbuf;         /* storage behind the last get-string result */
    size_t strbuf_cap;
    PyObject *ser_state;  /* state whose bytes are cached in ser_bytes */
    PyObject *ser_bytes;
    double last_time;
} Inst;

static void ilog(Inst *in, wsStatus st, const char *cat, const char *fmt, ...)
    __attribute__((format(printf, 4, 5)));
static void ilog(Inst *in, wsStatus st, const char *cat, const char *fmt, ...) {
    if (st == wsOK && !in->logging_on) return;
    va_list ap;
    va_start(ap, fmt);
    vemitf(&in->cb, in->name, st, cat, 0, fmt, ap);
    va_end(ap);
}

/* ------------------------------------------------------------------------ */
/* Thread states (defect 3)                                                  */
/* ------------------------------------------------------------------------ */

#ifndef WORM_NO_TSTATE_CACHE
static __thread int t_ready; /* this thread has a Python thread state */
static pthread_key_t g_tkey;
static int g_tkey_ok;
static pthread_once_t g_tkey_once = PTHREAD_ONCE_INIT;

/* Runs when a host thread that got a kept thread state from us exits:
 * drop that state (Ensure -> counter 2, Release(LOCKED) -> 1,
 * Release(UNLOCKED) -> 0 deletes it and releases the GIL). */
static void tstate_dtor(void *unused) {
    (void)unused;
    if (!py.IsInitialized || !py.IsInitialized()) return;
    if (!py.GILThisThread()) return;
    (void)py.GILEnsure();
    py.GILRelease(PyGILState_LOCKED);
    py.GILRelease(PyGILState_UNLOCKED);
}

/* The key destructor lives in this .so, so the .so must never be unloaded
 * while threads may still exit: pin it. */
static void make_tkey(void) {
    Dl_info info;
    if (dladdr((void *)&make_tkey, &info) && info.dli_fname)
        (void)dlopen(info.dli_fname, RTLD_NOW | RTLD_NOLOAD | RTLD_NODELETE);
    g_tkey_ok = pthread_key_create(&g_tkey, tstate_dtor) == 0;
}

static void __attribute__((noinline)) thread_prepare(void) {
    if (!py.GILThisThread()) {
        /* First call from a thread Python has never seen: create its thread
         * state once and keep the outer PyGILState reference forever, so the
         * per-call Ensure/Release pairs below just take and drop the GIL. */
        (void)py.GILEnsure();
        (void)py.EvalSaveThread();
        pthread_once(&g_tkey_once, make_tkey);
        if (g_tkey_ok) pthread_setspecific(g_tkey, (void *)1);
    }
    t_ready = 1;
}
#endif

static inline PyGILState_STATE gil_enter(void) {
#ifndef WORM_NO_TSTATE_CACHE
    if (UNLIKELY(!t_ready)) thread_prepare();
#endif
    return py.GILEnsure();
}

static inline void gil_leave(PyGILState_STATE g) { py.GILRelease(g); }

/* ------------------------------------------------------------------------ */
/* Small Python helpers (GIL held)                                           */
/* ------------------------------------------------------------------------ */

/* malloc'd UTF-8 copy of str(o); NULL on failure (error cleared). */
static char *py_str_utf8(PyObject *o) {
    if (!o) return NULL;
    PyObject *s = py.ObjectStr(o);
    if (!s) {
        py.ErrClear();
        return NULL;
    }
    PyObject *b = py.UnicodeAsUTF8String(s);
    py.DecRef(s);
    if (!b) {
        py.ErrClear();
        return NULL;
    }
    const char *c = py.BytesAsString(b);
    char *r = c ? strdup(c) : NULL;
    py.DecRef(b);
    return r;
}

static char *py_attr_str(PyObject *o, const char *attr) {
    PyObject *a = py.GetAttrString(o, attr);
    if (!a) {
        py.ErrClear();
        return NULL;
    }
    char *r = py_str_utf8(a);
    py.DecRef(a);
    return r;
}

/* "TypeName: message" (+ "\n" + traceback if want_tb) of a normalized exception. */
static char *format_exception(PyObject *t, PyObject *v, PyObject *tb, int want_tb) {
    char *tname = t ? py_attr_str(t, "__name__") : NULL;
    char *msg = v ? py_str_utf8(v) : NULL;
    char *tbtext = NULL;
    if (want_tb && tb) {
        PyObject *mod = py.ImportModule("traceback");
        PyObject *fn = mod ? py.GetAttrString(mod, "format_exception") : NULL;
        PyObject *args = fn ? py.TupleNew(3) : NULL;
        PyObject *lines = NULL;
        if (args) {
            py.IncRef(t);
            py.IncRef(v ? v : py.None);
            py.IncRef(tb);
            py.TupleSetItem(args, 0, t);
            py.TupleSetItem(args, 1, v ? v : py.None);
            py.TupleSetItem(args, 2, tb);
            lines = py.CallObject(fn, args);
        }
        if (lines) {
            PyObject *empty = py.UnicodeFromString("");
            PyObject *join = empty ? py.GetAttrString(empty, "join") : NULL;
            PyObject *a1 = join ? py.TupleNew(1) : NULL;
            if (a1) {
                py.IncRef(lines);
                py.TupleSetItem(a1, 0, lines);
                PyObject *txt = py.CallObject(join, a1);
                if (txt) {
                    tbtext = py_str_utf8(txt);
                    py.DecRef(txt);
                }
            }
            xdecref(a1);
            xdecref(join);
            xdecref(empty);
        }
        xdecref(lines);
        xdecref(args);
        xdecref(fn);
        xdecref(mod);
        if (py.ErrOccurred()) py.ErrClear();
    }
    const char *tn = tname ? tname : "Exception";
    size_t len = strlen(tn) + (msg ? strlen(msg) : 0) + (tbtext ? strlen(tbtext) : 0) + 8;
    char *out = malloc(len);
    if (out) {
        if (msg && *msg)
            snprintf(out, len, "%s: %s", tn, msg);
        else
            snprintf(out, len, "%s", tn);
        if (tbtext) {
            strcat(out, "\n");
            strcat(out, tbtext);
            size_t L = strlen(out);
            while (L && out[L - 1] == '\n') out[--L] = 0;
        }
    }
    free(tname);
    free(msg);
    free(tbtext);
    return out;
}

static PyObject *g_name_log_queue; /* interned "log_queue" */

/* Forward the slave's queued log messages to the host and clear the queue. */
static void drain_log(Inst *in) {
    PyObject *q;
    if (!in->m[M_LOG_QUEUE]) return;
    /* pythonfmu's _get_log_queue() is `return self.log_queue`: when the class
     * does not override it, the attribute read saves a Python frame per call */
    q = in->queue_attr ? py.GetAttr(in->obj, g_name_log_queue)
                       : py.CallObject(in->m[M_LOG_QUEUE], NULL);
    if (UNLIKELY(!q)) {
        py.ErrClear();
        return;
    }
    Py_ssize_t n = py.ListSize(q);
    if (LIKELY(n == 0)) {
        py.DecRef(q);
        return;
    }
    if (n < 0) {
        py.ErrClear();
        n = py.SeqSize(q);
        if (n < 0) {
            py.ErrClear();
            py.DecRef(q);
            return;
        }
    }
    for (Py_ssize_t i = 0; i < n; ++i) {
        PyObject *item = py.SeqGetItem(q, i);
        if (!item) {
            py.ErrClear();
            continue;
        }
        long st = wsOK;
        PyObject *s = py.GetAttrString(item, "status");
        if (s) {
            st = py.LongAsLong(s);
            py.DecRef(s);
        }
        if (py.ErrOccurred()) {
            py.ErrClear();
            st = wsOK;
        }
        if (st < wsOK || st > wsPending) st = wsWarning;
        if (st != wsOK || in->logging_on) {
            char *cat = py_attr_str(item, "category");
            char *msg = py_attr_str(item, "msg");
            emit(&in->cb, in->name, (wsStatus)st,
                 cat ? cat : status_category((wsStatus)st), msg ? msg : "", 0);
            free(cat);
            free(msg);
        }
        py.DecRef(item);
    }
    PyObject *clear = py.GetAttrString(q, "clear");
    if (clear) {
        PyObject *r = py.CallObject(clear, NULL);
        xdecref(r);
        py.DecRef(clear);
    }
    if (py.ErrOccurred()) py.ErrClear();
    py.DecRef(q);
}

/* A Python call failed: log "where: Type: message", after the messages the
 * slave queued before raising.  Returns wsError. */
static wsStatus py_fail(Inst *in, const char *where) {
    PyObject *t = NULL, *v = NULL, *tb = NULL;
    py.ErrFetch(&t, &v, &tb);
    drain_log(in);
    if (!t) {
        ilog(in, wsError, "logStatusError", "%s: Python call failed without an exception", where);
        return wsError;
    }
    py.ErrNormalize(&t, &v, &tb);
    char *text = format_exception(t, v, tb, in->logging_on);
    ilog(in, wsError, "logStatusError", "%s: %s", where, text ? text : "Python exception");
    free(text);
    xdecref(t);
    xdecref(v);
    xdecref(tb);
    return wsError;
}

/* Call a cached method with a tuple of `n` stolen arguments (any NULL
 * argument means its construction failed). Returns new ref or NULL. */
static PyObject *call_n(PyObject *m, int n, PyObject *a0, PyObject *a1, PyObject *a2) {
    PyObject *args = py.TupleNew(n);
    PyObject *av[3] = {a0, a1, a2};
    int bad = !args;
    for (int i = 0; i < n; ++i) {
        if (!av[i]) bad = 1;
        else if (args) py.TupleSetItem(args, i, av[i]);
        else py.DecRef(av[i]);
    }
    if (bad) {
        xdecref(args);
        return NULL;
    }
    PyObject *r = py.Call(m, args, NULL);
    py.DecRef(args);
    return r;
}

static PyObject *vr_list(const wsValueReference *vr, size_t n) {
    PyObject *l = py.ListNew((Py_ssize_t)n);
    if (!l) return NULL;
    for (size_t i = 0; i < n; ++i) {
        PyObject *o = py.LongFromLong((long)vr[i]);
        if (!o) {
            py.DecRef(l);
            return NULL;
        }
        py.ListSetItem(l, (Py_ssize_t)i, o);
    }
    return l;
}

/* ------------------------------------------------------------------------ */
/* Finding and starting Python                                               */
/* ------------------------------------------------------------------------ */

static pthread_mutex_t g_lock = PTHREAD_MUTEX_INITIALIZER;
static int g_py_ready;
static char g_origin[2 * PATH_MAX + 256]; /* where the interpreter came from */

typedef struct {
    const wsLogger *cb;
    const char *name;
    int logging_on;
} Ctx;

static void ctxlog(const Ctx *c, wsStatus st, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));
static void ctxlog(const Ctx *c, wsStatus st, const char *fmt, ...) {
    if (st == wsOK && !c->logging_on) return;
    va_list ap;
    va_start(ap, fmt);
    vemitf(c->cb, c->name, st, st == wsOK ? "logAll" : status_category(st), 1, fmt, ap);
    va_end(ap);
}

static int bind_python(void *h, char *err, size_t errlen) {
    for (size_t i = 0; i < sizeof py_symbols / sizeof py_symbols[0]; ++i) {
        void *p = dlsym(h, py_symbols[i].name);
        if (!p) {
            snprintf(err, errlen, "symbol %s not found", py_symbols[i].name);
            return 0;
        }
        *(void **)((char *)&py + py_symbols[i].offset) = p;
    }
    return 1;
}

static int file_exists(const char *p) {
    struct stat st;
    return p && *p && stat(p, &st) == 0;
}

/* "3.11" from Py_GetVersion() ("3.11.7 (main, ...)"); 0 on failure. */
static int py_version(int *major, int *minor) {
    const char *v = py.GetVersion ? py.GetVersion() : NULL;
    return v && sscanf(v, "%d.%d", major, minor) == 2;
}

/* Walk up from the directory of `lib` looking for <dir>/lib/pythonX.Y/os.py. */
static int guess_home(const char *lib, char *home, size_t len) {
    int ma, mi;
    char real[PATH_MAX], probe[PATH_MAX + 64];
    if (!py_version(&ma, &mi) || !realpath(lib, real)) return 0;
    for (int up = 0; up < 4; ++up) {
        char *slash = strrchr(real, '/');
        if (!slash || slash == real) return 0;
        *slash = 0;
        snprintf(probe, sizeof probe, "%s/lib/python%d.%d/os.py", real, ma, mi);
        if (file_exists(probe)) {
            snprintf(home, len, "%s", real);
            return 1;
        }
    }
    return 0;
}

typedef struct {
    int shared;
    char libdir[PATH_MAX], soname[256], ldlibrary[256], multiarch[128];
    char home[PATH_MAX], version[32], sitedirs[4 * PATH_MAX], exe[PATH_MAX];
} PyQuery;

/* Printed by the interpreter we ask; no ", $, \ or ` so it fits in "..." */
static const char QUERY_SCRIPT[] =
    "import sys,os,sysconfig as c;"
    "g=lambda k:str(c.get_config_var(k) or '');"
    "import site;"
    "v=[p for p in sys.path if p.rstrip('/').endswith(('site-packages','dist-packages'))]"
    " if sys.prefix!=sys.base_prefix else [];"
    "print('@@WORM_FMU_QUERY@@');"
    "print(g('Py_ENABLE_SHARED'));print(g('LIBDIR'));print(g('INSTSONAME'));"
    "print(g('LDLIBRARY'));print(g('MULTIARCH'));print(sys.base_prefix);"
    "print('%d.%d'%sys.version_info[:2]);print(os.pathsep.join(v));"
    "print(sys.executable)";

static void chomp(char *s) {
    size_t n = strlen(s);
    while (n && (s[n - 1] == '\n' || s[n - 1] == '\r')) s[--n] = 0;
}

/* Run `exe -I -c QUERY_SCRIPT`; 1 on success, else 0 with a reason in err. */
static int query_interpreter(const char *exe, PyQuery *q, char *err, size_t errlen) {
    /* static: large, and only ever used under g_lock */
    static char quoted[2 * PATH_MAX], cmd[4 * PATH_MAX + sizeof QUERY_SCRIPT];
    static char line[4 * PATH_MAX];
    size_t o = 0;
    quoted[o++] = '\'';
    for (const char *p = exe; *p && o < sizeof quoted - 6; ++p) {
        if (*p == '\'') {
            memcpy(quoted + o, "'\\''", 4);
            o += 4;
        } else {
            quoted[o++] = *p;
        }
    }
    quoted[o++] = '\'';
    quoted[o] = 0;
    snprintf(cmd, sizeof cmd, "%s -I -c \"%s\" 2>&1 </dev/null", quoted, QUERY_SCRIPT);
    FILE *p = popen(cmd, "r");
    if (!p) {
        snprintf(err, errlen, "could not run %s: %s", exe, strerror(errno));
        return 0;
    }
    char noise[512] = "";
    int field = -1;
    memset(q, 0, sizeof *q);
    while (fgets(line, sizeof line, p)) {
        chomp(line);
        if (field < 0) {
            if (strcmp(line, "@@WORM_FMU_QUERY@@") == 0) field = 0;
            else if (strlen(noise) + strlen(line) + 3 < sizeof noise) {
                if (*noise) strcat(noise, " | ");
                strcat(noise, line);
            }
            continue;
        }
        switch (field++) {
        case 0: q->shared = atoi(line) == 1; break;
        case 1: snprintf(q->libdir, sizeof q->libdir, "%s", line); break;
        case 2: snprintf(q->soname, sizeof q->soname, "%s", line); break;
        case 3: snprintf(q->ldlibrary, sizeof q->ldlibrary, "%s", line); break;
        case 4: snprintf(q->multiarch, sizeof q->multiarch, "%s", line); break;
        case 5: snprintf(q->home, sizeof q->home, "%s", line); break;
        case 6: snprintf(q->version, sizeof q->version, "%s", line); break;
        case 7: snprintf(q->sitedirs, sizeof q->sitedirs, "%s", line); break;
        case 8: snprintf(q->exe, sizeof q->exe, "%s", line); break;
        default: break;
        }
    }
    int rc = pclose(p);
    if (field < 9) {
        snprintf(err, errlen, "asking %s for its sysconfig failed (exit status %d)%s%s", exe,
                 rc == -1 ? -1 : WEXITSTATUS(rc), *noise ? ": " : "", noise);
        return 0;
    }
    return 1;
}

/* Append "path (dlerror)" to a list of what was tried. */
static void note_tried(char *buf, size_t len, const char *path, const char *why) {
    size_t n = strlen(buf);
    snprintf(buf + n, len - n, "%s%s (%s)", n ? "; " : "", path, why ? why : "not found");
}

static void *try_dlopen(const char *path, char *tried, size_t len) {
    void *h = dlopen(path, RTLD_NOW | RTLD_GLOBAL);
    if (!h) note_tried(tried, len, path, dlerror());
    return h;
}

/* exec(src, {name: value}) through builtins.exec (stable ABI); GIL held. */
static int run_snippet(const char *src, const char *name, const char *value) {
    PyObject *bi = py.ImportModule("builtins");
    PyObject *ex = bi ? py.GetAttrString(bi, "exec") : NULL;
    PyObject *g = py.DictNew();
    PyObject *v = py.UnicodeDecodeFS(value);
    PyObject *r = NULL;
    if (ex && g && v && py.DictSetItemString(g, name, v) == 0) {
        py.IncRef(g);
        r = call_n(ex, 2, py.UnicodeFromString(src), g, NULL);
    }
    int ok = r != NULL;
    xdecref(r);
    xdecref(v);
    xdecref(g);
    xdecref(ex);
    xdecref(bi);
    if (py.ErrOccurred()) py.ErrClear();
    return ok;
}

/* Load or attach to an interpreter; 1 when py.* is usable. g_lock held. */
static int python_startup(const Ctx *c) {
    /* static: large, and only ever used under g_lock */
    static char err[1024], tried[4096], lib[PATH_MAX], home[PATH_MAX], sitedirs[4 * PATH_MAX];
    static char cand[PATH_MAX + 300], madir[PATH_MAX + 130], hl[PATH_MAX + 8];
    static PyQuery q;
    void *h = NULL;
    const char *source = NULL;
    err[0] = tried[0] = lib[0] = home[0] = sitedirs[0] = 0;

    /* (a) the host process already runs Python */
    int (*isinit)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (isinit && isinit()) {
        if (!bind_python(RTLD_DEFAULT, err, sizeof err)) {
            ctxlog(c, wsFatal, "host process runs Python but %s in its global symbols", err);
            return 0;
        }
        snprintf(g_origin, sizeof g_origin, "host process's Python %.40s", py.GetVersion());
        return 1;
    }

    /* (b) find a shared libpython */
    const char *envlib = getenv("WORM_FMU_LIBPYTHON");
    const char *envpy = getenv("WORM_FMU_PYTHON");
    if (envlib && *envlib) {
        h = try_dlopen(envlib, tried, sizeof tried);
        if (!h) {
            ctxlog(c, wsFatal,
                 "WORM_FMU_LIBPYTHON=%s could not be loaded: %s. Point it at a shared "
                 "libpython3.x.so (python3 -c \"import sysconfig as s;"
                 "print(s.get_config_var('LIBDIR'), s.get_config_var('INSTSONAME'))\" prints "
                 "where it is), or unset it to let the FMU ask python3.",
                 envlib, tried);
            return 0;
        }
        snprintf(lib, sizeof lib, "%s", envlib);
        source = "WORM_FMU_LIBPYTHON";
    } else {
        const char *exe = (envpy && *envpy) ? envpy : "python3";
        if (query_interpreter(exe, &q, err, sizeof err)) {
            const char *names[2] = {q.soname, q.ldlibrary};
            for (int i = 0; i < 2 && !h; ++i) {
                if (!*names[i] || (i == 1 && strcmp(names[i], names[0]) == 0)) continue;
                if (strstr(names[i], ".a") && !strstr(names[i], ".so")) continue;
                const char *dirs[3] = {q.libdir, NULL, NULL};
                if (*q.multiarch) {
                    snprintf(madir, sizeof madir, "%s/%s", q.libdir, q.multiarch);
                    dirs[1] = madir;
                }
                snprintf(hl, sizeof hl, "%s/lib", q.home);
                dirs[2] = hl;
                for (int d = 0; d < 3 && !h; ++d) {
                    if (!dirs[d] || !*dirs[d]) continue;
                    snprintf(cand, sizeof cand, "%s/%s", dirs[d], names[i]);
                    if (!file_exists(cand)) {
                        note_tried(tried, sizeof tried, cand, "no such file");
                        continue;
                    }
                    if ((h = try_dlopen(cand, tried, sizeof tried)))
                        snprintf(lib, sizeof lib, "%s", cand);
                }
            }
            if (!h && q.shared && *q.soname) {
                if ((h = try_dlopen(q.soname, tried, sizeof tried)))
                    snprintf(lib, sizeof lib, "%s", q.soname);
            }
            if (h) {
                snprintf(home, sizeof home, "%s", q.home);
                snprintf(sitedirs, sizeof sitedirs, "%s", q.sitedirs);
                source = (envpy && *envpy) ? "WORM_FMU_PYTHON" : "python3 on PATH";
            } else if (!q.shared) {
                ctxlog(c, wsFatal,
                     "%s (Python %s, %s) has no shared libpython (Py_ENABLE_SHARED=0) and "
                     "none was found (tried: %s). Fix: install the shared library "
                     "(Debian/Ubuntu: apt install libpython%s; pyenv: "
                     "PYTHON_CONFIGURE_OPTS=--enable-shared pyenv install %s), or set "
                     "WORM_FMU_LIBPYTHON=/path/to/libpython3.x.so, or set WORM_FMU_PYTHON to "
                     "an interpreter built with --enable-shared.",
                     exe, q.version, q.exe, *tried ? tried : "nothing", q.version, q.version);
                return 0;
            } else if (envpy && *envpy) {
                ctxlog(c, wsFatal,
                     "WORM_FMU_PYTHON=%s (Python %s) reports a shared libpython but it could not "
                     "be loaded (tried: %s). Set WORM_FMU_LIBPYTHON=/path/to/libpython%s.so.",
                     envpy, q.version, tried, q.version);
                return 0;
            }
        } else if (envpy && *envpy) {
            ctxlog(c, wsFatal,
                 "WORM_FMU_PYTHON=%s: %s. Set it to a working python3 executable, or set "
                 "WORM_FMU_LIBPYTHON=/path/to/libpython3.x.so.",
                 envpy, err);
            return 0;
        } else {
            note_tried(tried, sizeof tried, "python3 on PATH", err);
        }
        /* last resort: well-known sonames on the default loader path */
        for (int mi = 13; mi >= 8 && !h; --mi) {
            char so[64];
            snprintf(so, sizeof so, "libpython3.%d.so.1.0", mi);
            h = try_dlopen(so, tried, sizeof tried);
            if (h) {
                Dl_info info;
                void *sym = dlsym(h, "Py_IsInitialized");
                if (sym && dladdr(sym, &info) && info.dli_fname)
                    snprintf(lib, sizeof lib, "%s", info.dli_fname);
                else
                    snprintf(lib, sizeof lib, "%s", so);
                source = "default loader path";
            }
        }
        if (!h) {
            ctxlog(c, wsFatal,
                 "no shared libpython found (tried: %s). This FMU needs CPython >= 3.8 with a "
                 "shared libpython: set WORM_FMU_LIBPYTHON=/path/to/libpython3.x.so, or "
                 "WORM_FMU_PYTHON=/path/to/python3, or put a python3 built with --enable-shared "
                 "on PATH (Debian/Ubuntu: apt install libpython3.11).",
                 tried);
            return 0;
        }
    }

    if (!bind_python(h, err, sizeof err)) {
        ctxlog(c, wsFatal, "%s (from %s) is not a usable libpython: %s", lib, source, err);
        return 0;
    }
    int ma = 0, mi = 0;
    if (!py_version(&ma, &mi) || ma != 3 || mi < 8) {
        ctxlog(c, wsFatal, "%s is Python %s; CPython >= 3.8 is needed", lib,
             py.GetVersion ? py.GetVersion() : "?");
        return 0;
    }
    if (py.IsInitialized()) { /* already running in this process, loaded locally */
        snprintf(g_origin, sizeof g_origin, "running Python %d.%d from %s", ma, mi, lib);
        return 1;
    }
    if (!*home) guess_home(lib, home, sizeof home);

    int set_home = 0;
    const char *userhome = getenv("PYTHONHOME");
    if (userhome && *userhome) {
        ctxlog(c, wsOK, "PYTHONHOME=%s is set and used as is", userhome);
    } else if (*home) {
        setenv("PYTHONHOME", home, 1);
        set_home = 1;
    }
    py.InitializeEx(0);
    if (!py.IsInitialized()) {
        ctxlog(c, wsFatal, "Py_InitializeEx failed for %s (PYTHONHOME=%s)", lib,
             userhome ? userhome : home);
        return 0;
    }
    snprintf(g_origin, sizeof g_origin, "embedded Python %d.%d from %s via %s (home %s)", ma, mi,
             lib, source, (userhome && *userhome) ? userhome : (*home ? home : "built-in"));

    /* We hold the GIL with the main thread state of this thread. */
    if (set_home) {
        unsetenv("PYTHONHOME"); /* do not leak it to the host's child processes */
        PyObject *os = py.ImportModule("os");
        PyObject *environ = os ? py.GetAttrString(os, "environ") : NULL;
        PyObject *pop = environ ? py.GetAttrString(environ, "pop") : NULL;
        if (pop) xdecref(call_n(pop, 2, py.UnicodeFromString("PYTHONHOME"),
                                (py.IncRef(py.None), py.None), NULL));
        xdecref(pop);
        xdecref(environ);
        xdecref(os);
        if (py.ErrOccurred()) py.ErrClear();
    }
    if (!py.SysGetObject("argv")) {
        PyObject *argv = py.ListNew(1);
        if (argv) {
            py.ListSetItem(argv, 0, py.UnicodeFromString(""));
            py.SysSetObject("argv", argv);
            py.DecRef(argv);
        }
    }
    if (*sitedirs) {
        /* The interpreter we asked is a venv: use the site directories it
         * sees (in its order) instead of the base installation's. */
        static const char snippet[] =
            "import sys, site\n"
            "sys.path[:] = [p for p in sys.path\n"
            "               if not p.rstrip('/').endswith(('site-packages', 'dist-packages'))]\n"
            "for d in _worm_dirs.split(':'):\n"
            "    if d:\n"
            "        site.addsitedir(d)\n";
        if (!run_snippet(snippet, "_worm_dirs", sitedirs)) {
            ctxlog(c, wsWarning, "could not add the site-packages of %s (%s)", q.exe, sitedirs);
        }
    }
    /* Free the GIL; this thread keeps its (main) thread state. */
    (void)py.EvalSaveThread();
    return 1;
}

/* ------------------------------------------------------------------------ */
/* Loading the slave class (GIL held)                                        */
/* ------------------------------------------------------------------------ */

#define CLASS_CACHE 16
static struct {
    char *res;
    PyObject *cls;
} g_classes[CLASS_CACHE]; /* protected by the GIL */

static int hexval(char c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

static char *uri_to_path(const char *uri) {
    const char *p;
    if (!uri) return NULL;
    if (strncmp(uri, "file://", 7) == 0) {
        p = uri + 7;
        if (strncmp(p, "localhost/", 10) == 0) p += 9;
        if (*p != '/') return NULL; /* file://host/... is not a local path */
    } else if (strncmp(uri, "file:/", 6) == 0) {
        p = uri + 5;
    } else if (uri[0] == '/') {
        p = uri;
    } else {
        return NULL;
    }
    char *out = malloc(strlen(p) + 1), *o = out;
    if (!out) return NULL;
    for (; *p; ++p) {
        int hi, lo;
        if (*p == '%' && (hi = hexval(p[1])) >= 0 && (lo = hexval(p[2])) >= 0) {
            *o++ = (char)(hi * 16 + lo);
            p += 2;
        } else {
            *o++ = *p;
        }
    }
    *o = 0;
    size_t n = strlen(out);
    while (n > 1 && out[n - 1] == '/') out[--n] = 0;
    return out;
}

static int read_module_name(const char *res, char *name, size_t len, char *err, size_t errlen) {
    char path[PATH_MAX + 32];
    snprintf(path, sizeof path, "%s/slavemodule.txt", res);
    FILE *f = fopen(path, "r");
    if (!f) {
        snprintf(err, errlen, "cannot open %s: %s", path, strerror(errno));
        return 0;
    }
    char *ok = fgets(name, (int)len, f);
    fclose(f);
    if (!ok) {
        snprintf(err, errlen, "%s is empty", path);
        return 0;
    }
    char *s = name;
    while (*s == ' ' || *s == '\t') ++s;
    memmove(name, s, strlen(s) + 1);
    size_t n = strlen(name);
    while (n && (name[n - 1] == '\n' || name[n - 1] == '\r' || name[n - 1] == ' ' ||
                 name[n - 1] == '\t'))
        name[--n] = 0;
    if (!n) {
        snprintf(err, errlen, "%s names no module", path);
        return 0;
    }
    return 1;
}

/* `slave_class`, else the unique non-abstract Fmi2Slave subclass with
 * do_step and get_real in dir(module) (longest MRO wins, like pythonfmu's
 * builder). New reference or NULL with a message in err. */
static PyObject *find_slave_class(PyObject *mod, const char *modname, char *err, size_t errlen) {
    if (py.HasAttrString(mod, "slave_class")) return py.GetAttrString(mod, "slave_class");

    PyObject *builtins = py.ImportModule("builtins");
    PyObject *type = builtins ? py.GetAttrString(builtins, "type") : NULL;
    xdecref(builtins);
    PyObject *pfmu = py.ImportModule("pythonfmu");
    PyObject *base = pfmu ? py.GetAttrString(pfmu, "Fmi2Slave") : NULL;
    xdecref(pfmu);
    if (py.ErrOccurred()) py.ErrClear();
    PyObject *names = py.ObjectDir(mod);
    PyObject *best = NULL;
    Py_ssize_t bestlen = -1;
    char tie[512] = "";
    Py_ssize_t n = names ? py.SeqSize(names) : -1;
    for (Py_ssize_t i = 0; type && i < n; ++i) {
        PyObject *nm = py.SeqGetItem(names, i);
        PyObject *obj = NULL;
        if (nm) {
            char *cname = py_str_utf8(nm);
            obj = cname ? py.GetAttrString(mod, cname) : NULL;
            free(cname);
            py.DecRef(nm);
        }
        if (!obj) {
            py.ErrClear();
            continue;
        }
        int ok = py.IsInstance(obj, type) == 1;
        if (ok && base) ok = obj != base && py.IsSubclass(obj, base) == 1;
        if (ok) ok = py.HasAttrString(obj, "do_step") && py.HasAttrString(obj, "get_real");
        if (ok) {
            PyObject *am = py.GetAttrString(obj, "__abstractmethods__");
            if (am) {
                if (py.SeqSize(am) > 0) ok = 0;
                py.DecRef(am);
            }
            py.ErrClear();
        }
        if (ok) {
            PyObject *mro = py.GetAttrString(obj, "__mro__");
            Py_ssize_t len = mro ? py.TupleSize(mro) : 0;
            xdecref(mro);
            py.ErrClear();
            if (len > bestlen) {
                xdecref(best);
                best = obj;
                bestlen = len;
                tie[0] = 0;
                continue;
            } else if (len == bestlen && obj != best) {
                char *a = py_attr_str(best, "__name__"), *b = py_attr_str(obj, "__name__");
                snprintf(tie, sizeof tie, "%s and %s", a ? a : "?", b ? b : "?");
                free(a);
                free(b);
            }
        }
        py.DecRef(obj);
    }
    xdecref(names);
    xdecref(type);
    xdecref(base);
    if (py.ErrOccurred()) py.ErrClear();
    if (best && *tie) {
        snprintf(err, errlen,
                 "module %s has more than one candidate slave class (%s); set "
                 "`slave_class = YourClass` in it",
                 modname, tie);
        py.DecRef(best);
        return NULL;
    }
    if (!best)
        snprintf(err, errlen,
                 "module %s defines no pythonfmu.Fmi2Slave subclass with do_step/get_real "
                 "(or set `slave_class = YourClass` in it)",
                 modname);
    return best;
}

/* New reference to the slave class for in->resources, or NULL (logged). */
static PyObject *load_slave_class(Inst *in) {
    char modname[256], err[1024];
    for (int i = 0; i < CLASS_CACHE; ++i)
        if (g_classes[i].res && strcmp(g_classes[i].res, in->resources) == 0) {
            py.IncRef(g_classes[i].cls);
            return g_classes[i].cls;
        }
    if (!read_module_name(in->resources, modname, sizeof modname, err, sizeof err)) {
        ilog(in, wsError, "logStatusError",
             "%s: %s (%s)", ws_abi.instantiate, err, ws_abi.resource_arg);
        return NULL;
    }
    PyObject *syspath = py.SysGetObject("path"); /* borrowed */
    PyObject *pres = py.UnicodeDecodeFS(in->resources);
    if (!syspath || !pres) {
        xdecref(pres);
        char where[200];
        snprintf(where, sizeof where, "%s: sys.path", ws_abi.instantiate);
        py_fail(in, where);
        return NULL;
    }
    /* appended, not prepended: the FMU's resources must not shadow the host's own packages
     * (its code lives under a package name unique to the FMU, see fmus/build.py) */
    int has = py.SeqContains(syspath, pres);
    if (has == 0) py.ListInsert(syspath, (Py_ssize_t)1 << 40, pres);
    if (py.ErrOccurred()) py.ErrClear();

    /* Another FMU (or the build step) may have imported a different module
     * of the same name: import ours afresh from our resources folder. */
    PyObject *mods = py.SysGetObject("modules");
    PyObject *old = mods ? py.DictGetItemString(mods, modname) : NULL; /* borrowed */
    if (old) {
        char *file = py_attr_str(old, "__file__");
        size_t rl = strlen(in->resources);
        int ours = file && strncmp(file, in->resources, rl) == 0 && file[rl] == '/';
        if (!ours) {
            py.DictDelItemString(mods, modname);
            Py_ssize_t idx = py.SeqIndex(syspath, pres);
            if (idx > 0) {
                py.SeqDelItem(syspath, idx);
                py.ListInsert(syspath, 0, pres);
            }
            PyObject *il = py.ImportModule("importlib");
            PyObject *inv = il ? py.GetAttrString(il, "invalidate_caches") : NULL;
            if (inv) xdecref(py.CallObject(inv, NULL));
            xdecref(inv);
            xdecref(il);
            if (py.ErrOccurred()) py.ErrClear();
        }
        free(file);
    }
    py.DecRef(pres);

    PyObject *mod = py.ImportModule(modname);
    if (!mod) {
        int lo = in->logging_on;
        in->logging_on = 1; /* always show the traceback of an import failure */
        char where[400];
        snprintf(where, sizeof where, "%s: importing module '%s' from %s", ws_abi.instantiate, modname,
                 in->resources);
        py_fail(in, where);
        in->logging_on = lo;
        return NULL;
    }
    PyObject *cls = find_slave_class(mod, modname, err, sizeof err);
    py.DecRef(mod);
    if (!cls) {
        if (py.ErrOccurred()) py.ErrClear();
        ilog(in, wsError, "logStatusError", "%s: %s", ws_abi.instantiate, err);
        return NULL;
    }
    for (int i = 0; i < CLASS_CACHE; ++i)
        if (!g_classes[i].res) {
            g_classes[i].res = strdup(in->resources);
            py.IncRef(cls);
            g_classes[i].cls = cls;
            break;
        }
    return cls;
}

/* forget the cached bytes of a state (Size + Serialize). GIL held. */
static void drop_ser_cache(Inst *in) {
    xdecref(in->ser_state);
    xdecref(in->ser_bytes);
    in->ser_state = in->ser_bytes = NULL;
}

static void drop_methods(Inst *in) {
    for (int i = 0; i < M_COUNT; ++i) {
        xdecref(in->m[i]);
        in->m[i] = NULL;
    }
    drop_ser_cache(in);
    xdecref(in->obj);
    in->obj = NULL;
}

/* Create the Python slave object and fetch its bound methods. GIL held. */
static int create_object(Inst *in) {
    PyObject *kw = py.DictNew(), *args = py.TupleNew(0), *obj = NULL;
    if (kw && args) {
        PyObject *a = py.UnicodeFromString(in->name), *b = py.UnicodeDecodeFS(in->resources),
                 *v = py.BoolFromLong(in->visible);
        if (a && b && v && py.DictSetItemString(kw, "instance_name", a) == 0 &&
            py.DictSetItemString(kw, "resources", b) == 0 &&
            py.DictSetItemString(kw, "visible", v) == 0)
            obj = py.Call(in->cls, args, kw);
        xdecref(a);
        xdecref(b);
        xdecref(v);
    }
    xdecref(kw);
    xdecref(args);
    if (!obj) {
        char *cn = py_attr_str(in->cls, "__name__");
        char where[300];
        snprintf(where, sizeof where, "%s: creating %s", ws_abi.instantiate, cn ? cn : "the slave");
        free(cn);
        int lo = in->logging_on;
        in->logging_on = 1;
        py_fail(in, where);
        in->logging_on = lo;
        return 0;
    }
    in->obj = obj;
    for (int i = 0; i < M_COUNT; ++i) {
        in->m[i] = py.GetAttrString(obj, method_names[i]);
        if (!in->m[i]) py.ErrClear();
    }
    in->queue_attr = 0;
    if (in->m[M_LOG_QUEUE]) {
        PyObject *pf = py.ImportModule("pythonfmu.fmi2slave");
        PyObject *base = pf ? py.GetAttrString(pf, "Fmi2Slave") : NULL;
        PyObject *f0 = base ? py.GetAttrString(base, "_get_log_queue") : NULL;
        PyObject *f1 = py.GetAttrString(in->cls, "_get_log_queue");
        if (!g_name_log_queue) g_name_log_queue = py.UnicodeInternFromString("log_queue");
        in->queue_attr = f0 && f0 == f1 && g_name_log_queue;
        xdecref(f1);
        xdecref(f0);
        xdecref(base);
        xdecref(pf);
        if (py.ErrOccurred()) py.ErrClear();
    }
    if (!in->m[M_DO_STEP]) {
        ilog(in, wsError, "logStatusError", "%s: the slave object has no do_step", ws_abi.instantiate);
        drop_methods(in);
        return 0;
    }
    drain_log(in);
    return 1;
}

/* ------------------------------------------------------------------------ */
/* The ABI-neutral calls (python_slave.h)                                    */
/* ------------------------------------------------------------------------ */

char *ws_resource_dir(const char *location) { return uri_to_path(location); }

void ws_log_early(const wsLogger *logger, const char *name, int logging_on, wsStatus st,
                  const char *fmt, ...) {
    if (st == wsOK && !logging_on) return;
    va_list ap;
    va_start(ap, fmt);
    vemitf(logger, name ? name : "", st, st == wsOK ? "logAll" : status_category(st), 1, fmt, ap);
    va_end(ap);
}

void ws_set_logging(wsInst *in, int on) { in->logging_on = on ? 1 : 0; }

double ws_last_time(const wsInst *in) { return in->last_time; }

void ws_log(wsInst *in, wsStatus st, const char *cat, const char *fmt, ...) {
    if (st == wsOK && !in->logging_on) return;
    va_list ap;
    va_start(ap, fmt);
    vemitf(&in->cb, in->name, st, cat, 0, fmt, ap);
    va_end(ap);
}

/* The token the FMU was built with (resources/guid.txt, written by fmus/build.py) must be the one
 * the host instantiates with: a model description from another build would otherwise bind its
 * value references to the wrong variables.  An FMU without the file (older builds) is not checked. */
static int guid_matches(Ctx *ctx, const char *res, const char *guid) {
    size_t n = strlen(res) + sizeof "/guid.txt";
    char *p = malloc(n);
    if (!p) return 1;
    snprintf(p, n, "%s/guid.txt", res);
    FILE *f = fopen(p, "r");
    free(p);
    if (!f) return 1;
    char want[128] = {0};
    size_t got = fread(want, 1, sizeof want - 1, f);
    fclose(f);
    while (got && (want[got - 1] == '\n' || want[got - 1] == '\r' || want[got - 1] == ' ')) want[--got] = 0;
    if (got && (!guid || strcmp(guid, want) != 0)) {
        ctxlog(ctx, wsError,
               "%s: %s %s is not this FMU's %s %s (the model description used "
               "comes from another build of the FMU; use the modelDescription.xml inside this .fmu)",
               ws_abi.instantiate, ws_abi.token_arg, guid ? guid : "(null)", ws_abi.token_name, want);
        return 0;
    }
    return 1;
}

wsInst *ws_instantiate(const char *name, char *res, const char *token, wsLogger logger,
                       void *abi_data, int visible, int logging_on) {
    Ctx ctx = {&logger, name ? name : "", logging_on ? 1 : 0};
    if (!guid_matches(&ctx, res, token)) {
        free(res);
        free(abi_data);
        return NULL;
    }
    pthread_mutex_lock(&g_lock);
    if (!g_py_ready) g_py_ready = python_startup(&ctx);
    int ready = g_py_ready;
    pthread_mutex_unlock(&g_lock);
    if (!ready) {
        free(res);
        free(abi_data);
        return NULL;
    }

    Inst *in = calloc(1, sizeof *in);
    if (!in) {
        free(res);
        free(abi_data);
        return NULL;
    }
    in->name = strdup(ctx.name);
    in->resources = res;
    in->cb = logger;
    in->abi_data = abi_data;
    in->logging_on = ctx.logging_on;
    in->visible = visible ? 1 : 0;

    PyGILState_STATE g = gil_enter();
    ilog(in, wsOK, "logAll", "%s; resources %s", g_origin, in->resources);
    int ok = (in->cls = load_slave_class(in)) != NULL && create_object(in);
    if (!ok) {
        drop_methods(in);
        xdecref(in->cls);
    }
    gil_leave(g);
    if (!ok) {
        free(in->name);
        free(in->resources);
        free(in->abi_data);
        free(in);
        return NULL;
    }
    return in;
}

void ws_free(wsInst *in) {
    if (!in) return;
    PyGILState_STATE g = gil_enter();
    drop_methods(in);
    xdecref(in->cls);
    gil_leave(g);
    free(in->strbuf);
    free(in->name);
    free(in->resources);
    free(in->abi_data);
    free(in);
}

/* Body shared by the calls whose result only matters for success. */
static wsStatus finish_call(Inst *in, PyObject *r, const char *fn) {
    wsStatus st;
    if (LIKELY(r != NULL)) {
        py.DecRef(r);
        drain_log(in);
        st = wsOK;
    } else {
        st = py_fail(in, fn);
    }
    return st;
}

static wsStatus missing(Inst *in, int mi, const char *fn) {
    ilog(in, wsError, "logStatusError", "%s: the Python slave has no method %s", fn,
         method_names[mi]);
    return wsError;
}

static wsStatus call_simple(Inst *in, int mi, const char *fn) {
    if (!in) return wsError;
    if (!in->m[mi]) return missing(in, mi, fn);
    PyGILState_STATE g = gil_enter();
    wsStatus st = finish_call(in, py.CallObject(in->m[mi], NULL), fn);
    gil_leave(g);
    return st;
}

wsStatus ws_setup(wsInst *in, const char *fn, double startTime, int stopTimeDefined, double stopTime,
                  int toleranceDefined, double tolerance) {
    if (!in) return wsError;
    if (!in->m[M_SETUP]) return missing(in, M_SETUP, fn);
    PyGILState_STATE g = gil_enter();
    PyObject *stop = stopTimeDefined ? py.FloatFromDouble(stopTime) : (py.IncRef(py.None), py.None);
    PyObject *tol = toleranceDefined ? py.FloatFromDouble(tolerance) : (py.IncRef(py.None), py.None);
    PyObject *r = call_n(in->m[M_SETUP], 3, py.FloatFromDouble(startTime), stop, tol);
    wsStatus st = finish_call(in, r, fn);
    if (st == wsOK) in->last_time = startTime;
    gil_leave(g);
    return st;
}

wsStatus ws_call(wsInst *in, int which, const char *fn) {
    static const int mi[] = {M_ENTER_INIT, M_EXIT_INIT, M_TERMINATE};
    return call_simple(in, mi[which], fn);
}

wsStatus ws_reset(wsInst *in, const char *fn) {
    if (!in) return wsError;
    if (in->m[M_RESET]) return call_simple(in, M_RESET, fn);
    /* pythonfmu's own wrapper resets by creating the slave object anew */
    PyGILState_STATE g = gil_enter();
    drop_methods(in);
    wsStatus st = create_object(in) ? wsOK : wsError;
    gil_leave(g);
    return st;
}

wsStatus ws_do_step(wsInst *in, const char *fn, double currentCommunicationPoint,
                    double communicationStepSize) {
    if (UNLIKELY(!in)) return wsError;
    if (UNLIKELY(!in->m[M_DO_STEP])) return missing(in, M_DO_STEP, fn);
    PyGILState_STATE g = gil_enter();
    wsStatus st;
    PyObject *r = call_n(in->m[M_DO_STEP], 2, py.FloatFromDouble(currentCommunicationPoint),
                         py.FloatFromDouble(communicationStepSize), NULL);
    if (UNLIKELY(!r)) {
        st = py_fail(in, fn);
    } else {
        int ok = py.IsTrue(r);
        py.DecRef(r);
        if (UNLIKELY(ok < 0)) {
            st = py_fail(in, fn);
        } else {
            drain_log(in);
            if (LIKELY(ok)) {
                in->last_time = currentCommunicationPoint + communicationStepSize;
                st = wsOK;
            } else {
                ilog(in, wsError, "logStatusError",
                     "%s: do_step(%.17g, %.17g) returned a false value", fn, currentCommunicationPoint,
                     communicationStepSize);
                st = wsError;
            }
        }
    }
    gil_leave(g);
    return st;
}

/* -- getters ------------------------------------------------------------- */

/* per kind: the slave's getter and setter */
static const int get_method[] = {M_GET_REAL, M_GET_INTEGER, M_GET_BOOLEAN, M_GET_BOOLEAN};
static const int set_method[] = {M_SET_REAL, M_SET_INTEGER, M_SET_BOOLEAN, M_SET_BOOLEAN};

/* Call get_xxx(vrs); returns the result (new ref) and its length, or NULL
 * with the failure already logged into *st. */
static PyObject *get_values(Inst *in, int mi, const char *fn, const wsValueReference vr[],
                            size_t nvr, Py_ssize_t *n, int *islist, wsStatus *st) {
    PyObject *r = call_n(in->m[mi], 1, vr_list(vr, nvr), NULL, NULL);
    if (UNLIKELY(!r)) {
        *st = py_fail(in, fn);
        return NULL;
    }
    *n = py.ListSize(r);
    *islist = *n >= 0;
    if (UNLIKELY(!*islist)) {
        py.ErrClear();
        *n = py.SeqSize(r);
        if (*n < 0) {
            py.DecRef(r);
            *st = py_fail(in, fn);
            return NULL;
        }
    }
    if (UNLIKELY((size_t)*n != nvr)) {
        py.DecRef(r);
        drain_log(in);
        ilog(in, wsError, "logStatusError",
             "%s: Python %s returned %zd values for %zu value references", fn, method_names[mi],
             *n, nvr);
        *st = wsError;
        return NULL;
    }
    return r;
}

/* The checks every scalar get/set makes before touching Python: 1 to go on, 0 to return *st. */
static int scalar_args_ok(Inst *in, const wsValueReference vr[], size_t nvr, const void *buf,
                          const char *fn, int mi, wsStatus *st) {
    if (UNLIKELY(!in)) { *st = wsError; return 0; }
    if (nvr == 0) { *st = wsOK; return 0; }
    if (!vr || !buf) {
        ilog(in, wsError, "logStatusError", "%s: NULL array", fn);
        *st = wsError;
        return 0;
    }
    if (UNLIKELY(!in->m[mi])) { *st = missing(in, mi, fn); return 0; }
    return 1;
}

wsStatus ws_get(wsInst *in, const char *fn, int kind, const wsValueReference vr[], size_t nvr,
                void *out) {
    int mi = get_method[kind];
    wsStatus st;
    if (!scalar_args_ok(in, vr, nvr, out, fn, mi, &st)) return st;
    PyGILState_STATE g = gil_enter();
    st = wsOK;
    Py_ssize_t n;
    int islist;
    PyObject *r = get_values(in, mi, fn, vr, nvr, &n, &islist, &st);
    if (r) {
        for (Py_ssize_t i = 0; i < n; ++i) {
            PyObject *item = islist ? py.ListGetItem(r, i) : py.SeqGetItem(r, i);
            if (!item) {
                st = wsError;
                break;
            }
            if (kind == WS_FLOAT64) {
                double d = py.FloatAsDouble(item);
                if (UNLIKELY(d == -1.0 && py.ErrOccurred())) st = wsError;
                ((double *)out)[i] = d;
            } else if (kind == WS_INT32) {
                long l = py.LongAsLong(item);
                if (UNLIKELY(l == -1 && py.ErrOccurred())) st = wsError;
                else if (l < INT_MIN || l > INT_MAX) {
                    ilog(in, wsError, "logStatusError",
                         "%s: value %ld of valueReference %u does not fit %s", fn, l, vr[i],
                         ws_abi.int32_type);
                    st = wsError;
                }
                ((int *)out)[i] = (int)l;
            } else {
                int t = py.IsTrue(item);
                if (t < 0) st = wsError;
                if (kind == WS_BOOL_INT) ((int *)out)[i] = t > 0 ? 1 : 0;
                else ((bool *)out)[i] = t > 0;
            }
            if (!islist) py.DecRef(item);
            if (UNLIKELY(st != wsOK)) break;
        }
        py.DecRef(r);
        if (UNLIKELY(st != wsOK)) {
            if (py.ErrOccurred()) st = py_fail(in, fn);
            else drain_log(in);
        } else {
            drain_log(in);
        }
    }
    gil_leave(g);
    return st;
}

wsStatus ws_get_string(wsInst *in, const char *fn, const wsValueReference vr[], size_t nvr,
                       const char *value[]) {
    if (!in) return wsError;
    if (nvr == 0) return wsOK;
    if (!vr || !value) return wsError;
    if (!in->m[M_GET_STRING]) return missing(in, M_GET_STRING, fn);
    PyGILState_STATE g = gil_enter();
    wsStatus st = wsOK;
    Py_ssize_t n;
    int islist;
    PyObject *r = get_values(in, M_GET_STRING, fn, vr, nvr, &n, &islist, &st);
    PyObject **bs = r ? calloc((size_t)n, sizeof *bs) : NULL;
    if (r && !bs) st = wsError;
    if (bs) {
        size_t total = 0;
        for (Py_ssize_t i = 0; i < n && st == wsOK; ++i) {
            PyObject *item = py.SeqGetItem(r, i);
            bs[i] = item ? py.UnicodeAsUTF8String(item) : NULL;
            xdecref(item);
            if (!bs[i]) st = py_fail(in, fn);
            else total += (size_t)py.BytesSize(bs[i]) + 1;
        }
        if (st == wsOK && total > in->strbuf_cap) {
            char *nb = realloc(in->strbuf, total);
            if (nb) {
                in->strbuf = nb;
                in->strbuf_cap = total;
            } else {
                st = wsError;
            }
        }
        if (st == wsOK) {
            char *p = in->strbuf;
            for (Py_ssize_t i = 0; i < n; ++i) {
                size_t L = (size_t)py.BytesSize(bs[i]);
                memcpy(p, py.BytesAsString(bs[i]), L);
                p[L] = 0;
                value[i] = p;
                p += L + 1;
            }
            drain_log(in);
        }
        for (Py_ssize_t i = 0; i < n; ++i) xdecref(bs[i]);
        free(bs);
    }
    xdecref(r);
    gil_leave(g);
    return st;
}

/* -- setters ------------------------------------------------------------- */

wsStatus ws_set(wsInst *in, const char *fn, int kind, const wsValueReference vr[], size_t nvr,
                const void *values) {
    int mi = set_method[kind];
    wsStatus st;
    if (!scalar_args_ok(in, vr, nvr, values, fn, mi, &st)) return st;
    PyGILState_STATE g = gil_enter();
    PyObject *vals = py.ListNew((Py_ssize_t)nvr);
    for (size_t i = 0; vals && i < nvr; ++i) {
        PyObject *o;
        if (kind == WS_FLOAT64) o = py.FloatFromDouble(((const double *)values)[i]);
        else if (kind == WS_INT32) o = py.LongFromLong(((const int *)values)[i]);
        else if (kind == WS_BOOL_INT) o = py.BoolFromLong(((const int *)values)[i] != 0);
        else o = py.BoolFromLong(((const bool *)values)[i] ? 1 : 0);
        if (!o) {
            py.DecRef(vals);
            vals = NULL;
            break;
        }
        py.ListSetItem(vals, (Py_ssize_t)i, o);
    }
    PyObject *r = call_n(in->m[mi], 2, vr_list(vr, nvr), vals, NULL);
    st = finish_call(in, r, fn);
    gil_leave(g);
    return st;
}

wsStatus ws_set_string(wsInst *in, const char *fn, const wsValueReference vr[], size_t nvr,
                       const char *const value[]) {
    if (!in) return wsError;
    if (nvr == 0) return wsOK;
    if (!vr || !value) return wsError;
    if (!in->m[M_SET_STRING]) return missing(in, M_SET_STRING, fn);
    PyGILState_STATE g = gil_enter();
    PyObject *vals = py.ListNew((Py_ssize_t)nvr);
    for (size_t i = 0; vals && i < nvr; ++i) {
        PyObject *o = py.UnicodeFromString(value[i] ? value[i] : "");
        if (!o) {
            py.DecRef(vals);
            vals = NULL;
            break;
        }
        py.ListSetItem(vals, (Py_ssize_t)i, o);
    }
    PyObject *r = call_n(in->m[M_SET_STRING], 2, vr_list(vr, nvr), vals, NULL);
    wsStatus st = finish_call(in, r, fn);
    gil_leave(g);
    return st;
}

/* -- FMU state ------------------------------------------------------------ */

/* Put a new state object into *FMUstate. A non-NULL *FMUstate is a previous state of ours
 * (the standard lets the host pass one back to be overwritten): release it, and the cached
 * serialisation if it belonged to it. Called with the GIL held. */
/* the end of GetFMUstate and DeSerializeFMUstate: s (a new reference, NULL if the Python call
   failed) becomes *FMUstate, replacing the state it held. GIL held. */
static wsStatus store_state(Inst *in, const char *fn, void **FMUstate, PyObject *s) {
    if (!s) return py_fail(in, fn);
    if (*FMUstate) {
        if (in->ser_state == *FMUstate) drop_ser_cache(in);
        py.DecRef((PyObject *)*FMUstate);
    }
    *FMUstate = s;
    drain_log(in);
    return wsOK;
}

wsStatus ws_get_state(wsInst *in, const char *fn, void **FMUstate) {
    if (!in || !FMUstate) return wsError;
    if (!in->m[M_GET_STATE]) return missing(in, M_GET_STATE, fn);
    PyGILState_STATE g = gil_enter();
    wsStatus st = store_state(in, fn, FMUstate, py.CallObject(in->m[M_GET_STATE], NULL));
    gil_leave(g);
    return st;
}

wsStatus ws_set_state(wsInst *in, const char *fn, void *FMUstate) {
    if (!in) return wsError;
    if (!FMUstate) {
        ilog(in, wsError, "logStatusError", "%s: NULL state", fn);
        return wsError;
    }
    if (!in->m[M_SET_STATE]) return missing(in, M_SET_STATE, fn);
    PyGILState_STATE g = gil_enter();
    py.IncRef((PyObject *)FMUstate);
    wsStatus st = finish_call(in, call_n(in->m[M_SET_STATE], 1, FMUstate, NULL, NULL), fn);
    gil_leave(g);
    return st;
}

wsStatus ws_free_state(wsInst *in, void **FMUstate) {
    if (!in) return wsError;
    if (!FMUstate || !*FMUstate) return wsOK;
    PyGILState_STATE g = gil_enter();
    if (in->ser_state == *FMUstate) drop_ser_cache(in);
    py.DecRef((PyObject *)*FMUstate);
    *FMUstate = NULL;
    gil_leave(g);
    return wsOK;
}

/* bytes of a state, cached so Size + Serialize call Python once. GIL held. */
static PyObject *state_bytes(Inst *in, PyObject *s, const char *fn, wsStatus *st) {
    if (in->ser_state == s && in->ser_bytes) return in->ser_bytes;
    if (!in->m[M_STATE_TO_BYTES]) {
        *st = missing(in, M_STATE_TO_BYTES, fn);
        return NULL;
    }
    py.IncRef(s);
    PyObject *b = call_n(in->m[M_STATE_TO_BYTES], 1, s, NULL, NULL);
    if (!b || py.BytesSize(b) < 0) {
        xdecref(b);
        *st = py_fail(in, fn);
        return NULL;
    }
    xdecref(in->ser_state);
    xdecref(in->ser_bytes);
    py.IncRef(s);
    in->ser_state = s;
    in->ser_bytes = b;
    return b;
}

wsStatus ws_state_size(wsInst *in, const char *fn, void *FMUstate, size_t *size) {
    if (!in || !FMUstate || !size) return wsError;
    PyGILState_STATE g = gil_enter();
    wsStatus st = wsOK;
    PyObject *b = state_bytes(in, FMUstate, fn, &st);
    if (b) {
        *size = (size_t)py.BytesSize(b);
        drain_log(in);
    }
    gil_leave(g);
    return st;
}

wsStatus ws_serialize(wsInst *in, const char *fn, void *FMUstate, char serializedState[], size_t size) {
    if (!in || !FMUstate || (!serializedState && size)) return wsError;
    PyGILState_STATE g = gil_enter();
    wsStatus st = wsOK;
    PyObject *b = state_bytes(in, FMUstate, fn, &st);
    if (b) {
        size_t n = (size_t)py.BytesSize(b);
        if (n != size) {
            ilog(in, wsError, "logStatusError",
                 "%s: buffer of %zu bytes given, the state needs %zu (ask "
                 "%s)",
                 fn, size, n, ws_abi.state_size_fn);
            st = wsError;
        } else {
            memcpy(serializedState, py.BytesAsString(b), n);
            drain_log(in);
        }
        drop_ser_cache(in); /* release the cached copy */
    }
    gil_leave(g);
    return st;
}

wsStatus ws_deserialize(wsInst *in, const char *fn, const char serializedState[], size_t size,
                        void **FMUstate) {
    if (!in || !FMUstate || (!serializedState && size)) return wsError;
    if (!in->m[M_STATE_FROM_BYTES]) return missing(in, M_STATE_FROM_BYTES, fn);
    PyGILState_STATE g = gil_enter();
    PyObject *s = call_n(in->m[M_STATE_FROM_BYTES], 1,
                         py.BytesFromStringAndSize(serializedState ? serializedState : "",
                                                   (Py_ssize_t)size),
                         NULL, NULL);
    wsStatus st = store_state(in, fn, FMUstate, s);
    gil_leave(g);
    return st;
}
