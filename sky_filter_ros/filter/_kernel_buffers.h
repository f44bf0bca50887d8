/* The one check every compiled kernel of the package (_forest_kernel.c, _patch_kernel.c,
 * _blend_kernel.c, _mask_kernel.c) makes of its array arguments: a C-contiguous buffer of the
 * item type the kernel reads, writable where it writes, so that no kernel reads a byte outside
 * an array or takes one type for another. Included, not linked: each kernel is its own extension module.
 *
 * Plain C and the CPython buffer protocol only (no numpy headers).
 */
#ifndef SKY_FILTER_KERNEL_BUFFERS_H
#define SKY_FILTER_KERNEL_BUFFERS_H

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <string.h>

/* the name of a struct format's item type, for the error message */
static const char *kernel_type_name(const char *format) {
    switch (format[0]) {
    case 'B': return "uint8";
    case 'i': return "int32";
    case 'q': return "int64";
    case 'f': return "float32";
    case 'd': return "float64";
    default: return format;
    }
}

/* Takes ``object``'s buffer into ``view``: C-contiguous, items of ``itemsize`` bytes in the
 * struct ``format`` ("B", "i", "q", "f" or "d"; numpy's "l" is taken for "q" where it is 8
 * bytes), writable when ``writable``. On failure nothing is held and a TypeError names the
 * function and the argument (or the buffer protocol's own error says why). */
static int kernel_buffer(PyObject *object, Py_buffer *view, const char *format,
                         Py_ssize_t itemsize, int writable, const char *function,
                         const char *name) {
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(object, view, flags) != 0) {
        return -1;
    }
    const char *f = view->format ? view->format : "B";
    if (f[0] == '<' || f[0] == '=' || f[0] == '@' || f[0] == '|') {
        f++;
    }
    int same = view->itemsize == itemsize &&
               (strcmp(f, format) == 0 ||
                (strcmp(format, "q") == 0 && strcmp(f, "l") == 0 && itemsize == 8));
    if (!same) {
        PyBuffer_Release(view);
        PyErr_Format(PyExc_TypeError, "%s: %s must be a contiguous %s array", function, name,
                     kernel_type_name(format));
        return -1;
    }
    return 0;
}

#endif
