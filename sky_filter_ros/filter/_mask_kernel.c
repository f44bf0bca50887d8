/* The mask's one full-size pass, compiled: the cell map of 8-bit sky probabilities interpolated
 * to the frame, thresholded and cut to the field of view, written once (dense_mask.mask_from_cells).
 *
 * Why C: OpenCV makes the same mask in three full-size passes (a bilinear resize of the cell map,
 * a threshold, an AND with the field of view), 0.5-0.7 ms a 1280x966 frame on one core. Nearly all
 * of a frame lies between four cell centres on one side of the threshold, where the interpolated
 * values cannot cross it: those runs are written as a constant (or a copy of the field-of-view
 * row), and only the pixels between cells of both kinds are interpolated.
 *
 * The interpolation, at every pixel (y, x) of a frame of rows x cols cells of CELL px:
 *
 *     along each axis u of n cells: t = 2u + 1 - CELL, s = floor(t / 2CELL), c = (t - 2CELL s) * 256 / 2CELL,
 *     clamped at the ends (s < 0 or s >= n - 1: s = 0 or n - 1, c = 0);
 *     up = (sum of the four p8 * (256 - c or c) along y and x  +  32768) >> 16,
 *
 * the exact bilinear value rounded half up: what OpenCV's INTER_LINEAR_EXACT gives at an integer
 * scale (bit-exact on every platform by design), the frame past the last whole cell repeating its
 * border. dense_mask.py computes it with OpenCV where this module is not built, and the tests
 * hold the two equal. usable = up > level ? 0 : 255, then AND the field of view when one is given.
 *
 * Plain C and the CPython buffer protocol only (no numpy headers), built like _forest_kernel; its
 * arrays checked as every kernel's are (_kernel_buffers.h).
 */
#include "_kernel_buffers.h"

#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* source cell s0, its neighbour s1 and the neighbour's weight c (of 256) at output coordinate u */
static void axis_weights(Py_ssize_t u, Py_ssize_t n, Py_ssize_t cell, Py_ssize_t *s0,
                         Py_ssize_t *s1, uint32_t *c) {
    const Py_ssize_t t = 2 * u + 1 - cell, two = 2 * cell;
    Py_ssize_t s = (t >= 0) ? t / two : -((-t + two - 1) / two); /* floor division */
    uint32_t w = (uint32_t)((t - two * s) * (256 / two));
    if (s < 0) {
        s = 0;
        w = 0;
    }
    if (s >= n - 1) {
        s = n - 1;
        w = 0;
    }
    *s0 = s;
    *s1 = (w == 0) ? s : s + 1;
    *c = w;
}

/* columns [from, to) of a row all sky (kind 0: zeros) or all usable (kind 1: 255, or the
 * field of view's own bytes); kind -1 writes nothing */
static inline void write_span(uint8_t *row, const uint8_t *fov_row, Py_ssize_t from, Py_ssize_t to,
                              int kind) {
    if (kind < 0 || to <= from) {
        return;
    }
    if (kind == 0) {
        memset(row + from, 0, (size_t)(to - from));
    } else if (fov_row) {
        memcpy(row + from, fov_row + from, (size_t)(to - from));
    } else {
        memset(row + from, 255, (size_t)(to - from));
    }
}

/* usable(p8, rows, cols, cell, level, fov, out, height, width): see the file's comment. fov is
 * None or height * width bytes (0 or 255); out height * width bytes. */
static PyObject *usable(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *op, *of, *oo;
    Py_ssize_t rows, cols, cell, level, height, width;
    if (!PyArg_ParseTuple(args, "OnnnnOOnn", &op, &rows, &cols, &cell, &level, &of, &oo, &height,
                          &width)) {
        return NULL;
    }
    if (rows < 1 || cols < 1 || height < 1 || width < 1 || cell < 1 || cell > 128 ||
        256 % (2 * cell) != 0) {
        PyErr_SetString(PyExc_ValueError, "usable: rows, cols, height and width must be positive "
                        "and 2 * cell a divisor of 256");
        return NULL;
    }
    Py_buffer bp, bf, bo;
    const int has_fov = of != Py_None;
    if (kernel_buffer(op, &bp, "B", 1, 0, "usable", "p8")) {
        return NULL;
    }
    if (has_fov && kernel_buffer(of, &bf, "B", 1, 0, "usable", "fov")) {
        PyBuffer_Release(&bp);
        return NULL;
    }
    if (kernel_buffer(oo, &bo, "B", 1, 1, "usable", "out")) {
        PyBuffer_Release(&bp);
        if (has_fov) {
            PyBuffer_Release(&bf);
        }
        return NULL;
    }
    PyObject *result = NULL;
    Py_ssize_t *sx0 = NULL, *sx1 = NULL, *run_at = NULL;
    uint32_t *cx = NULL;
    uint8_t *verdict = NULL;
    if (bp.len != rows * cols || bo.len != height * width || (has_fov && bf.len != bo.len)) {
        PyErr_SetString(PyExc_ValueError, "usable: p8 must hold rows * cols bytes, out (and fov) "
                        "height * width");
        goto done;
    }
    sx0 = malloc(sizeof(Py_ssize_t) * (size_t)width);
    sx1 = malloc(sizeof(Py_ssize_t) * (size_t)width);
    run_at = malloc(sizeof(Py_ssize_t) * (size_t)(width + 1));
    cx = malloc(sizeof(uint32_t) * (size_t)width);
    verdict = malloc((size_t)(width + 1));
    if (!sx0 || !sx1 || !run_at || !cx || !verdict) {
        PyErr_NoMemory();
        goto done;
    }
    const uint8_t *p8 = bp.buf, *fov = has_fov ? bf.buf : NULL;
    uint8_t *out = bo.buf;
    Py_BEGIN_ALLOW_THREADS
    /* the runs of columns between the same two cell columns: the same on every row */
    Py_ssize_t runs = 0;
    for (Py_ssize_t x = 0; x < width; x++) {
        axis_weights(x, cols, cell, &sx0[x], &sx1[x], &cx[x]);
        if (x == 0 || sx0[x] != sx0[x - 1] || sx1[x] != sx1[x - 1]) {
            run_at[runs++] = x;
        }
    }
    run_at[runs] = width;
    Py_ssize_t band0 = -1, band1 = -1, mixed = 0;
    for (Py_ssize_t y = 0; y < height; y++) {
        Py_ssize_t r0, r1;
        uint32_t cy;
        axis_weights(y, rows, cell, &r0, &r1, &cy);
        const uint8_t *a = p8 + r0 * cols, *b = p8 + r1 * cols;
        uint8_t *o = out + y * width;
        const uint8_t *f = has_fov ? fov + y * width : NULL;
        if (r0 != band0 || r1 != band1) {
            /* a new band of rows between two cell rows: each run's verdict from its four cells
             * (the interpolated values lie between them): 0 all sky, 1 all usable, 2 both */
            band0 = r0;
            band1 = r1;
            mixed = 0;
            for (Py_ssize_t r = 0; r < runs; r++) {
                const Py_ssize_t k0 = sx0[run_at[r]], k1 = sx1[run_at[r]];
                const uint8_t c0 = a[k0], c1 = a[k1], c2 = b[k0], c3 = b[k1];
                uint8_t hi = c0 > c1 ? c0 : c1, lo = c0 < c1 ? c0 : c1;
                hi = hi > c2 ? hi : c2;
                hi = hi > c3 ? hi : c3;
                lo = lo < c2 ? lo : c2;
                lo = lo < c3 ? lo : c3;
                verdict[r] = (hi <= level) ? 1 : (lo > level) ? 0 : 2;
                mixed += verdict[r] == 2;
            }
        } else if (mixed == 0 && f == NULL) { /* the band's rows are all the same */
            memcpy(o, o - width, (size_t)width);
            continue;
        }
        /* constant runs are written in spans as long as their verdict holds: a memset per run
         * of 16 px would cost more than the interpolation it saves */
        Py_ssize_t span = 0;
        int span_kind = -1; /* 0: all sky, 1: all usable, -1: none open */
        for (Py_ssize_t r = 0; r < runs; r++) {
            const Py_ssize_t x = run_at[r], end = run_at[r + 1];
            int kind = verdict[r];
            uint32_t v0 = 0, v1 = 0;
            if (kind == 2) { /* this row's values along y, in 256ths, and their verdict */
                const Py_ssize_t k0 = sx0[x], k1 = sx1[x];
                v0 = a[k0] * (256u - cy) + b[k0] * cy;
                v1 = a[k1] * (256u - cy) + b[k1] * cy;
                const uint32_t lo = v0 < v1 ? v0 : v1, hi = v0 < v1 ? v1 : v0;
                kind = ((Py_ssize_t)((hi * 256u + 32768u) >> 16) <= level) ? 1
                       : ((Py_ssize_t)((lo * 256u + 32768u) >> 16) > level) ? 0 : 2;
            }
            if (kind != span_kind) {
                write_span(o, f, span, x, span_kind);
                span = x;
                span_kind = kind == 2 ? -1 : kind;
            }
            if (kind == 2) {
                for (Py_ssize_t i = x; i < end; i++) {
                    const uint32_t c = cx[i];
                    const Py_ssize_t up = (Py_ssize_t)((v0 * (256u - c) + v1 * c + 32768u) >> 16);
                    o[i] = up > level ? 0 : 255;
                }
                if (f) {
                    for (Py_ssize_t i = x; i < end; i++) {
                        o[i] &= f[i];
                    }
                }
                span = end;
            }
        }
        write_span(o, f, span, width, span_kind);
    }
    Py_END_ALLOW_THREADS
    result = Py_None;
    Py_INCREF(result);
done:
    free(sx0);
    free(sx1);
    free(run_at);
    free(cx);
    free(verdict);
    PyBuffer_Release(&bp);
    if (has_fov) {
        PyBuffer_Release(&bf);
    }
    PyBuffer_Release(&bo);
    return result;
}

static PyMethodDef methods[] = {
    {"usable", usable, METH_VARARGS,
     "usable(p8, rows, cols, cell, level, fov, out, height, width): the mono8 mask (255 = "
     "usable) of a cell map of 8-bit sky probabilities, interpolated as OpenCV's "
     "INTER_LINEAR_EXACT, thresholded at level and cut to fov (None: the whole frame)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_mask_kernel",
    "The compiled full-size pass of sky_filter_ros.filter.dense_mask (optional).", -1, methods,
};

PyMODINIT_FUNC PyInit__mask_kernel(void) {
    return PyModule_Create(&module);
}
