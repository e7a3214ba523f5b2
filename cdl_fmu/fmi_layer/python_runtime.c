/*
 * The CPython runtime for the Python backend: the stable ABI by dlsym, finding and starting the interpreter, and
 * the GIL (see python_runtime.h).
 */
#define _GNU_SOURCE
#include "python_runtime.h"

#include <dlfcn.h>
#include <errno.h>
#include <limits.h>
#include <pthread.h>
#include <spawn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

extern char** environ;

PyApi py;

static pthread_mutex_t g_py_lock = PTHREAD_MUTEX_INITIALIZER;
static int g_py_ready = 0;             /* 1: symbols resolved and the interpreter running */
static int g_started_here = 0;         /* this library started the interpreter */
static __thread int t_thread_ready = 0; /* this host thread keeps one Python thread state */

int python_started_here(void) { return g_started_here; }

static int is_file(const char* p) {
    struct stat st;
    return p && stat(p, &st) == 0 && S_ISREG(st.st_mode);
}

/* ------------------------------------------------------------------ starting Python */
typedef struct {
    char executable[PATH_MAX], library[PATH_MAX], home[PATH_MAX], version[32];
} PythonInfo;

/* Ask a Python executable (from $CDL_FMU_PYTHON) for its libpython, home and version. */
static int query_python(const char* exe, PythonInfo* info, char* err, size_t errn) {
    static const char* script =
        "import sys, sysconfig, os\n"
        "d = sysconfig.get_config_var('LIBDIR') or ''\n"
        "names = [sysconfig.get_config_var('INSTSONAME'), sysconfig.get_config_var('LDLIBRARY')]\n"
        "libs = [os.path.join(d, n) for n in names if n and n.endswith(('.so', '.dylib')) or (n and '.so.' in n)]\n"
        "libs = [p for p in libs if os.path.isfile(p)]\n"
        "print(sys.executable); print(libs[0] if libs else ''); print(sys.base_prefix)\n"
        "print('%d.%d' % sys.version_info[:2])\n";
    int fd[2];
    if (pipe(fd) != 0) { snprintf(err, errn, "pipe: %s", strerror(errno)); return 0; }
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_adddup2(&fa, fd[1], 1);
    posix_spawn_file_actions_addclose(&fa, fd[0]);
    char* argv[] = {(char*)exe, "-I", "-c", (char*)script, NULL};
    pid_t pid;
    int rc = posix_spawn(&pid, exe, &fa, NULL, argv, environ);
    posix_spawn_file_actions_destroy(&fa);
    close(fd[1]);
    if (rc != 0) {
        close(fd[0]);
        snprintf(err, errn, "CDL_FMU_PYTHON=%s cannot be run: %s", exe, strerror(rc));
        return 0;
    }
    char out[4 * PATH_MAX + 64];
    size_t k = 0;
    ssize_t r;
    while (k < sizeof out - 1 && (r = read(fd[0], out + k, sizeof out - 1 - k)) > 0) k += (size_t)r;
    out[k] = 0;
    close(fd[0]);
    int status = 0;
    waitpid(pid, &status, 0);
    char* lines[4] = {0};
    char* save = NULL;
    int n = 0;
    for (char* tok = strtok_r(out, "\n", &save); tok && n < 4; tok = strtok_r(NULL, "\n", &save)) lines[n++] = tok;
    if (!WIFEXITED(status) || WEXITSTATUS(status) != 0 || n < 4) {
        snprintf(err, errn, "CDL_FMU_PYTHON=%s did not answer as a Python 3 interpreter", exe);
        return 0;
    }
    snprintf(info->executable, sizeof info->executable, "%s", lines[0]);
    snprintf(info->library, sizeof info->library, "%s", lines[1]);
    snprintf(info->home, sizeof info->home, "%s", lines[2]);
    snprintf(info->version, sizeof info->version, "%s", lines[3]);
    return 1;
}

/* Every function of PY_API by its name from the library h (RTLD_DEFAULT: the host's), and None. */
static int resolve_symbols(void* h, const char* where, char* err, size_t errn) {
#define PY_RESOLVE(result, name, args)                                                  \
    *(void**)(&py.name) = dlsym(h, #name);                                              \
    if (!py.name) {                                                                     \
        snprintf(err, errn, "%s has no %s", where, #name);                              \
        return 0;                                                                       \
    }
    PY_API(PY_RESOLVE)
#undef PY_RESOLVE
    *(void**)(&py.Py_SetProgramName) = dlsym(h, "Py_SetProgramName");
    *(void**)(&py.Py_SetPythonHome) = dlsym(h, "Py_SetPythonHome");
    py.None = (PyObject*)dlsym(h, "_Py_NoneStruct");
    if (!py.None) { snprintf(err, errn, "%s has no _Py_NoneStruct", where); return 0; }
    return 1;
}

/* The standard library must be there before Py_Initialize, which aborts the process otherwise. */
static int stdlib_present(const PythonInfo* info) {
    char p[sizeof info->home + sizeof info->version + 64]; /* room for every home and version: never truncated */
    snprintf(p, sizeof p, "%s/lib/python%s/encodings/__init__.py", info->home, info->version);
    if (is_file(p)) return 1;
    snprintf(p, sizeof p, "%s/lib64/python%s/encodings/__init__.py", info->home, info->version);
    return is_file(p);
}

/* Resolve the API and start (or join) the interpreter; once per process and library. */
int python_ready(const Model* m, char* err, size_t errn) {
    pthread_mutex_lock(&g_py_lock);
    if (g_py_ready) { pthread_mutex_unlock(&g_py_lock); return 1; }
    int ok = 0;
    int (*is_init)(void);
    *(void**)(&is_init) = dlsym(RTLD_DEFAULT, "Py_IsInitialized"); /* POSIX's way from an object to a function */
    if (is_init && is_init()) {
        ok = resolve_symbols(RTLD_DEFAULT, "the host's Python", err, errn);
    } else {
        PythonInfo info;
        memset(&info, 0, sizeof info);
        const char* over = getenv("CDL_FMU_PYTHON");
        if (over && *over) {
            if (!query_python(over, &info, err, errn)) goto done;
        } else {
            snprintf(info.executable, sizeof info.executable, "%s", m->python_executable ? m->python_executable : "");
            snprintf(info.library, sizeof info.library, "%s", m->python_library ? m->python_library : "");
            snprintf(info.home, sizeof info.home, "%s", m->python_home ? m->python_home : "");
            snprintf(info.version, sizeof info.version, "%s", m->python_version ? m->python_version : "");
        }
        if (!info.library[0] || !is_file(info.library)) {
            snprintf(err, errn, "no usable Python: the shared libpython '%s' %s (set CDL_FMU_PYTHON to a Python 3 "
                     "executable with NumPy, built with --enable-shared)", info.library,
                     info.library[0] ? "does not exist" : "is unknown");
            goto done;
        }
        void* h = dlopen(info.library, RTLD_NOW | RTLD_GLOBAL);
        if (!h) { snprintf(err, errn, "no usable Python: %s", dlerror()); goto done; }
        if (!resolve_symbols(h, info.library, err, errn)) goto done;
        if (!py.Py_IsInitialized()) {
            if (!stdlib_present(&info)) {
                snprintf(err, errn, "no usable Python: no standard library for Python %s under '%s' "
                         "(set CDL_FMU_PYTHON)", info.version, info.home);
                goto done;
            }
            /* strings handed to Py_SetProgramName/Py_SetPythonHome must live for the process */
            if (py.Py_SetProgramName && info.executable[0]) {
                wchar_t* w = py.Py_DecodeLocale(info.executable, NULL);
                if (w) py.Py_SetProgramName(w);
            }
            if (py.Py_SetPythonHome && info.home[0]) {
                wchar_t* w = py.Py_DecodeLocale(info.home, NULL);
                if (w) py.Py_SetPythonHome(w);
            }
            py.Py_InitializeEx(0); /* 0: the host keeps its signal handlers */
            g_started_here = 1;
            py.PyEval_SaveThread(); /* release the GIL; threads take it with PyGILState_Ensure */
        }
        ok = 1;
    }
    if (ok) g_py_ready = 1;
done:
    pthread_mutex_unlock(&g_py_lock);
    return ok;
}

/* Take the GIL. The first call in a host thread keeps that thread's Python thread state for
 * good (one extra PyGILState_Ensure that is never released), so later calls only hand over
 * the GIL instead of creating and destroying a thread state each time. */
PyGILState_STATE gil_enter(void) {
    PyGILState_STATE g = py.PyGILState_Ensure();
    if (!t_thread_ready) {
        t_thread_ready = 1;
        py.PyGILState_Ensure();
    }
    return g;
}

void gil_leave(PyGILState_STATE g) { py.PyGILState_Release(g); }
