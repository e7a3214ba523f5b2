/*
 * The CPython runtime for the Python backend (backend_python.c): the stable ABI's functions resolved with dlsym from
 * one list of names (PY_API), finding and starting the interpreter (or joining the host's), and the GIL.
 *
 *  - the library links no libpython and loads in any host (no LD_PRELOAD). In a Python host it uses the host's
 *    interpreter; elsewhere it dlopens the libpython recorded at build time (resources/cdlfmu_layer.txt) or the
 *    one of $CDL_FMU_PYTHON, starts it once per process and never tears it down, so no exit order can crash;
 *  - one Python thread state is kept per host thread, so a call costs one GIL hand-over.
 *
 * Linux (POSIX) only: Windows FMUs of the Python flavour carry PythonFMU's own binary.
 */
#ifndef CDLFMU_PYTHON_RUNTIME_H
#define CDLFMU_PYTHON_RUNTIME_H

#include <stddef.h>
#include <sys/types.h>
#include <wchar.h>

#include "layer.h"

typedef struct _object PyObject;
typedef ssize_t Py_ssize_t;
typedef int PyGILState_STATE;
typedef void PyThreadState;

/* The CPython functions the backend calls: (result, name, arguments), each resolved by its name, once. */
#define PY_API(X)                                                                      \
    X(int, Py_IsInitialized, (void))                                                   \
    X(void, Py_InitializeEx, (int))                                                    \
    X(wchar_t*, Py_DecodeLocale, (const char*, size_t*))                               \
    X(PyThreadState*, PyEval_SaveThread, (void))                                       \
    X(PyGILState_STATE, PyGILState_Ensure, (void))                                     \
    X(void, PyGILState_Release, (PyGILState_STATE))                                    \
    X(PyObject*, PyImport_ImportModule, (const char*))                                 \
    X(PyObject*, PyObject_GetAttrString, (PyObject*, const char*))                     \
    X(PyObject*, PyObject_Call, (PyObject*, PyObject*, PyObject*))                     \
    X(PyObject*, PyObject_CallMethodObjArgs, (PyObject*, PyObject*, ...))              \
    X(PyObject*, PyObject_CallFunctionObjArgs, (PyObject*, ...))                       \
    X(PyObject*, PyTuple_New, (Py_ssize_t))                                            \
    X(int, PyTuple_SetItem, (PyObject*, Py_ssize_t, PyObject*))                        \
    X(PyObject*, PyList_New, (Py_ssize_t))                                             \
    X(int, PyList_SetItem, (PyObject*, Py_ssize_t, PyObject*))                         \
    X(Py_ssize_t, PySequence_Size, (PyObject*))                                        \
    X(PyObject*, PySequence_GetItem, (PyObject*, Py_ssize_t))                          \
    X(PyObject*, PyLong_FromLong, (long))                                              \
    X(long, PyLong_AsLong, (PyObject*))                                                \
    X(void*, PyLong_AsVoidPtr, (PyObject*))                                            \
    X(PyObject*, PyFloat_FromDouble, (double))                                         \
    X(double, PyFloat_AsDouble, (PyObject*))                                           \
    X(PyObject*, PyUnicode_FromString, (const char*))                                  \
    X(PyObject*, PyUnicode_InternFromString, (const char*))                            \
    X(PyObject*, PyUnicode_AsUTF8String, (PyObject*))                                  \
    X(char*, PyBytes_AsString, (PyObject*))                                            \
    X(Py_ssize_t, PyBytes_Size, (PyObject*))                                           \
    X(PyObject*, PyBytes_FromStringAndSize, (const char*, Py_ssize_t))                 \
    X(int, PyObject_IsTrue, (PyObject*))                                               \
    X(PyObject*, PyBool_FromLong, (long))                                              \
    X(void, Py_IncRef, (PyObject*))                                                    \
    X(void, Py_DecRef, (PyObject*))                                                    \
    X(PyObject*, PyErr_Occurred, (void))                                               \
    X(void, PyErr_Fetch, (PyObject**, PyObject**, PyObject**))                         \
    X(void, PyErr_NormalizeException, (PyObject**, PyObject**, PyObject**))            \
    X(void, PyErr_Clear, (void))                                                       \
    X(PyObject*, PyObject_Str, (PyObject*))                                            \
    X(PyObject*, PyDict_New, (void))                                                   \
    X(int, PyDict_SetItemString, (PyObject*, const char*, PyObject*))

#define PY_FIELD(result, name, args) result(*name) args;
typedef struct {
    PY_API(PY_FIELD)
    /* deprecated since 3.11 but present; without them the interpreter finds its home from the host */
    void (*Py_SetProgramName)(const wchar_t*);
    void (*Py_SetPythonHome)(const wchar_t*);
    PyObject* None;
} PyApi;
#undef PY_FIELD

extern PyApi py;

/* Resolve the API and start (or join) the interpreter; once per process and library (0 with err: unusable). */
int python_ready(const Model* m, char* err, size_t errn);
/* This library started the interpreter (the host is not a Python process). */
int python_started_here(void);
/* Take and give back the GIL (the first call in a host thread keeps that thread's Python thread state). */
PyGILState_STATE gil_enter(void);
void gil_leave(PyGILState_STATE g);

#endif
