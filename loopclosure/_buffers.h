/* Buffers handed in from Python: each wanted array C-contiguous and of its expected size, or an
error naming it. Shared by the compiled kernels (_hamming.c, _nearest.c). */
#ifndef LOOPCLOSURE_BUFFERS_H
#define LOOPCLOSURE_BUFFERS_H

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <string.h>

typedef struct {
    PyObject *obj;  /* Py_None: an absent optional array (its view stays empty) */
    int writable;
    const char *name;
    Py_ssize_t itemsize, count;
} Want;

static inline void release_all(Py_buffer *views, int n) {
    for (int i = 0; i < n; i++)
        PyBuffer_Release(&views[i]);  /* a no-op on a view never taken */
}

/* every wanted buffer, C-contiguous and of its size, or none of them (and the error set) */
static inline int take_all(const Want *wants, Py_buffer *views, int n) {
    memset(views, 0, sizeof(Py_buffer) * n);
    for (int i = 0; i < n; i++) {
        if (wants[i].obj == Py_None)
            continue;
        int flags = wants[i].writable ? PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS : PyBUF_C_CONTIGUOUS;
        if (PyObject_GetBuffer(wants[i].obj, &views[i], flags) < 0) {
            memset(&views[i], 0, sizeof(Py_buffer));
            release_all(views, i);
            return -1;
        }
        if (views[i].len != wants[i].itemsize * wants[i].count) {
            PyErr_Format(PyExc_ValueError, "%s holds %zd bytes, expected %zd", wants[i].name, views[i].len,
                         wants[i].itemsize * wants[i].count);
            release_all(views, i + 1);
            return -1;
        }
    }
    return 0;
}

#endif
