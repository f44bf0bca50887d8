/* A study, not part of the package: the mask's per-cell maps (dense_mask.cell_maps) compiled,
 * to see whether C beats OpenCV's passes on the mask route (research/cells_kernel/study.py).
 *
 * The question: on the mask route (no ORB) the cell features are the largest step after the
 * quarter-size copy, and much of their cost is not arithmetic: FAST hands back one Python
 * KeyPoint object per corner (0.3 us each, 1,500 corners on a textured frame) where only
 * their count per cell is read, and each OpenCV call on these small images costs more in
 * its set-up than in its pixels.
 *
 * For each 16 px cell (4 x 4 pixels of the quarter-size copy), the same bytes as the OpenCV
 * passes (the study checks them equal):
 *   - its mean B, G, R as uint8: the area resize's rounding, half to even (cvRound);
 *   - on the grey copy (BGR2GRAY's fixed point in OpenCV 4.6-4.11:
 *     (3735 B + 19235 G + 9798 R + 16384) >> 15): the mean of grey, of grey squared and of
 *     |Sobel dx| + |Sobel dy| (3x3, borders reflected without the edge pixel, OpenCV's
 *     default), integer sums divided by 16, exact in float32;
 *   - how many FAST corners it holds: the 9-of-16 segment test with non-maximum suppression,
 *     its score the largest threshold at which the pixel is still a corner (less one), as
 *     OpenCV's FAST scores it.
 *
 * Plain C and the CPython buffer protocol only (no numpy headers); its arrays checked as the
 * package's kernels check theirs (sky_filter_ros/filter/_kernel_buffers.h, on the include path
 * that study.py gives the build).
 */
#include "_kernel_buffers.h"

#include <stdint.h>
#include <stdlib.h>
#include <string.h>

static int take(PyObject *object, Py_buffer *view, int writable, Py_ssize_t itemsize,
                const char *format, const char *name) {
    return kernel_buffer(object, view, format, itemsize, writable, "cell_maps", name);
}

/* the 16 pixels of FAST's circle of radius 3, clockwise from the top, as (dx, dy) */
static const int CIRCLE[16][2] = {
    {0, -3}, {1, -3}, {2, -2}, {3, -1}, {3, 0}, {3, 1}, {2, 2}, {1, 3},
    {0, 3}, {-1, 3}, {-2, 2}, {-3, 1}, {-3, 0}, {-3, -1}, {-2, -2}, {-1, -3},
};

/* 1 when the 16 bits of a circle (bit k: pixel k beyond the threshold) hold 9 in a row,
 * around the circle */
static inline int nine_in_a_row(uint32_t bits) {
    uint32_t m = bits | (bits << 16), r = m;
    for (int i = 1; i < 9; i++) {
        r &= m >> i;
    }
    return (r & 0xFFFFu) != 0;
}

/* the largest threshold at which a corner stays one, less one (OpenCV's cornerScore<16>):
 * over the 16 arcs of 9 pixels, the largest of their smallest differences v - x, and the
 * smallest of their largest */
static int corner_score(const uint8_t *p, const Py_ssize_t *offset, int t) {
    const int v = p[0];
    int d[25], lo2[24], hi2[24], lo4[22], hi4[22];
    for (int k = 0; k < 25; k++) {
        d[k] = v - p[offset[k & 15]];
    }
    for (int k = 0; k < 24; k++) {  /* the arcs of 2, 4, 8 and then 9 pixels */
        lo2[k] = d[k] < d[k + 1] ? d[k] : d[k + 1];
        hi2[k] = d[k] > d[k + 1] ? d[k] : d[k + 1];
    }
    for (int k = 0; k < 22; k++) {
        lo4[k] = lo2[k] < lo2[k + 2] ? lo2[k] : lo2[k + 2];
        hi4[k] = hi2[k] > hi2[k + 2] ? hi2[k] : hi2[k + 2];
    }
    int a0 = t, b0 = 0;
    for (int s = 0; s < 16; s++) {
        int m = lo4[s] < lo4[s + 4] ? lo4[s] : lo4[s + 4];
        m = d[s + 8] < m ? d[s + 8] : m;
        a0 = m > a0 ? m : a0;
    }
    b0 = -a0;
    for (int s = 0; s < 16; s++) {
        int m = hi4[s] > hi4[s + 4] ? hi4[s] : hi4[s + 4];
        m = d[s + 8] > m ? d[s + 8] : m;
        b0 = m < b0 ? m : b0;
    }
    return -b0 - 1;
}

/* index of a neighbour at -1 or +1 with the edge pixel not repeated (BORDER_REFLECT_101) */
static inline Py_ssize_t reflect(Py_ssize_t i, Py_ssize_t n) {
    if (n == 1) {
        return 0;
    }
    return i < 0 ? 1 : (i >= n ? n - 2 : i);
}

/* area mean of 16 uint8 values as the area resize rounds it: to nearest, half to even */
static inline uint8_t mean16(unsigned sum) {
    unsigned q = sum >> 4, r = sum & 15u;
    return (uint8_t)(q + (r > 8u || (r == 8u && (q & 1u))));
}

/* cell_maps(quarter, width, rows, cols, threshold, cell, stats, counts) -> corners found.
 * quarter: uint8 BGR rows of ``width`` pixels, at least rows * 4 of them and width >= cols * 4;
 * cell: rows * cols * 3 uint8 out; stats: rows * cols * 3 float32 out (grey mean, grey squared
 * mean, gradient mean per cell); counts: rows * cols float32 out. */
static PyObject *cell_maps(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *oq, *oc, *os, *on;
    Py_ssize_t width, rows, cols;
    int threshold;
    if (!PyArg_ParseTuple(args, "OnnniOOO", &oq, &width, &rows, &cols, &threshold, &oc, &os,
                          &on)) {
        return NULL;
    }
    if (rows < 1 || cols < 1 || width < cols * 4) {
        PyErr_SetString(PyExc_ValueError, "cell_maps: rows and cols must be >= 1 and the "
                        "quarter at least cols * 4 wide");
        return NULL;
    }
    Py_buffer bq, bc, bs, bn;
    if (take(oq, &bq, 0, 1, "B", "quarter")) {
        return NULL;
    }
    if (take(oc, &bc, 1, 1, "B", "cell")) {
        PyBuffer_Release(&bq);
        return NULL;
    }
    if (take(os, &bs, 1, 4, "f", "stats")) {
        PyBuffer_Release(&bq);
        PyBuffer_Release(&bc);
        return NULL;
    }
    if (take(on, &bn, 1, 4, "f", "counts")) {
        PyBuffer_Release(&bq);
        PyBuffer_Release(&bc);
        PyBuffer_Release(&bs);
        return NULL;
    }
    PyObject *result = NULL;
    const Py_ssize_t qh = rows * 4, qw = cols * 4, n_cells = rows * cols;
    if (bq.len < qh * width * 3 || bc.len != n_cells * 3 || bs.len != n_cells * 3 * 4 ||
        bn.len != n_cells * 4) {
        PyErr_SetString(PyExc_ValueError, "cell_maps: the quarter must hold rows * 4 rows of "
                        "width BGR pixels, cell and stats rows * cols * 3 values, counts "
                        "rows * cols");
        goto done;
    }
    if (threshold < 0) {
        threshold = 0;
    } else if (threshold > 255) {
        threshold = 255;
    }
    uint8_t *grey = PyMem_Malloc((size_t)(qh * qw));
    uint8_t *score = PyMem_Calloc((size_t)(qh * qw), 1);
    uint16_t *grad = PyMem_Malloc((size_t)(qh * qw) * sizeof(uint16_t));
    uint8_t *restrict lo = PyMem_Malloc((size_t)qw * 3);  /* a row of v - t, v + t, candidates */
    uint8_t *restrict hi = lo + qw, *restrict candidate = lo + 2 * qw;
    if (grey == NULL || score == NULL || grad == NULL || lo == NULL) {
        PyMem_Free(grey);
        PyMem_Free(score);
        PyMem_Free(grad);
        PyMem_Free(lo);
        PyErr_NoMemory();
        goto done;
    }
    long corners = 0;
    const uint8_t *quarter = bq.buf;
    uint8_t *cell = bc.buf;
    float *stats = bs.buf, *counts = bn.buf;
    Py_BEGIN_ALLOW_THREADS
    /* grey (a pass the compiler vectorises) */
    for (Py_ssize_t y = 0; y < qh; y++) {
        const uint8_t *row = quarter + y * width * 3;
        uint8_t *g = grey + y * qw;
        for (Py_ssize_t x = 0; x < qw; x++) {
            g[x] = (uint8_t)((3735u * row[3 * x] + 19235u * row[3 * x + 1] +
                              9798u * row[3 * x + 2] + 16384u) >> 15);
        }
    }
    /* |Sobel dx| + |Sobel dy|, the inner columns apart from the two edge ones */
    for (Py_ssize_t y = 0; y < qh; y++) {
        const uint8_t *up = grey + reflect(y - 1, qh) * qw, *mid = grey + y * qw;
        const uint8_t *down = grey + reflect(y + 1, qh) * qw;
        uint16_t *out = grad + y * qw;
        for (Py_ssize_t x = 1; x + 1 < qw; x++) {
            const int dx = (up[x + 1] + 2 * mid[x + 1] + down[x + 1]) -
                           (up[x - 1] + 2 * mid[x - 1] + down[x - 1]);
            const int dy = (down[x - 1] + 2 * down[x] + down[x + 1]) -
                           (up[x - 1] + 2 * up[x] + up[x + 1]);
            out[x] = (uint16_t)(abs(dx) + abs(dy));
        }
        const Py_ssize_t edges[2] = {0, qw - 1};
        for (int e = 0; e < 2; e++) {
            const Py_ssize_t x = edges[e], l = reflect(x - 1, qw), r = reflect(x + 1, qw);
            const int dx = (up[r] + 2 * mid[r] + down[r]) - (up[l] + 2 * mid[l] + down[l]);
            const int dy = (down[l] + 2 * down[x] + down[r]) - (up[l] + 2 * up[x] + up[r]);
            out[x] = (uint16_t)(abs(dx) + abs(dy));
        }
    }
    /* each cell's 16 pixels: B, G, R, grey, grey squared and gradient summed in registers */
    for (Py_ssize_t cy = 0; cy < rows; cy++) {
        for (Py_ssize_t cx = 0; cx < cols; cx++) {
            unsigned sb = 0, sg = 0, sr = 0, sv = 0, sv2 = 0, sd = 0;
            for (Py_ssize_t y = cy * 4; y < cy * 4 + 4; y++) {
                const uint8_t *row = quarter + y * width * 3 + cx * 12;
                const uint8_t *g = grey + y * qw + cx * 4;
                const uint16_t *d = grad + y * qw + cx * 4;
                for (int x = 0; x < 4; x++) {
                    sb += row[3 * x];
                    sg += row[3 * x + 1];
                    sr += row[3 * x + 2];
                    sv += g[x];
                    sv2 += (unsigned)g[x] * g[x];
                    sd += d[x];
                }
            }
            const Py_ssize_t c = cy * cols + cx;
            cell[3 * c] = mean16(sb);
            cell[3 * c + 1] = mean16(sg);
            cell[3 * c + 2] = mean16(sr);
            stats[3 * c] = (float)sv / 16.0f;
            stats[3 * c + 1] = (float)sv2 / 16.0f;
            stats[3 * c + 2] = (float)sd / 16.0f;
            counts[c] = 0.0f;
        }
    }
    /* FAST on every pixel 3 or more from the edge: the segment test and score, then the
     * corners whose score beats all 8 neighbours' (0 where no corner) */
    if (qh > 6 && qw > 6) {
        Py_ssize_t offset[16];
        for (int k = 0; k < 16; k++) {
            offset[k] = CIRCLE[k][1] * qw + CIRCLE[k][0];
        }
        for (Py_ssize_t y = 3; y < qh - 3; y++) {
            const uint8_t *restrict centre = grey + y * qw;
            /* v - t and v + t saturated to 0..255 keep the tests exact in 8 bits: nothing is
             * below 0 or above 255 */
            for (Py_ssize_t x = 0; x < qw; x++) {
                const int v = centre[x];
                lo[x] = (uint8_t)(v > threshold ? v - threshold : 0);
                hi[x] = (uint8_t)(v + threshold < 255 ? v + threshold : 255);
            }
            /* 9 in a row hold pixel 0 or 8, and pixel 4 or 12: the few pixels that pass both
             * on one side get the whole test (8-bit passes the compiler vectorises) */
            const uint8_t *restrict p0 = centre + offset[0], *restrict p4 = centre + offset[4];
            const uint8_t *restrict p8 = centre + offset[8], *restrict p12 = centre + offset[12];
            for (Py_ssize_t x = 3; x < qw - 3; x++) {
                const int d = ((p0[x] < lo[x]) | (p8[x] < lo[x])) & ((p4[x] < lo[x]) | (p12[x] < lo[x]));
                const int b = ((p0[x] > hi[x]) | (p8[x] > hi[x])) & ((p4[x] > hi[x]) | (p12[x] > hi[x]));
                candidate[x] = (uint8_t)(d | b);
            }
            for (Py_ssize_t x = 3; x < qw - 3; x++) {
                if (!candidate[x]) {
                    continue;
                }
                uint32_t dark = 0, bright = 0;
                for (int k = 0; k < 16; k++) {
                    const uint8_t w = centre[x + offset[k]];
                    dark |= (uint32_t)(w < lo[x]) << k;
                    bright |= (uint32_t)(w > hi[x]) << k;
                }
                if (nine_in_a_row(dark) || nine_in_a_row(bright)) {
                    score[y * qw + x] = (uint8_t)corner_score(centre + x, offset, threshold);
                }
            }
        }
        for (Py_ssize_t y = 3; y < qh - 3; y++) {
            for (Py_ssize_t x = 3; x < qw - 3; x++) {
                const uint8_t *s = score + y * qw + x;
                const int v = s[0];
                if (v == 0) {  /* no corner (a corner's score is at least threshold - 1) */
                    continue;
                }
                if (v > s[-1] && v > s[1] && v > s[-qw - 1] && v > s[-qw] && v > s[-qw + 1] &&
                    v > s[qw - 1] && v > s[qw] && v > s[qw + 1]) {
                    counts[(y / 4) * cols + x / 4] += 1.0f;
                    corners++;
                }
            }
        }
    }
    Py_END_ALLOW_THREADS
    PyMem_Free(grey);
    PyMem_Free(score);
    PyMem_Free(grad);
    PyMem_Free(lo);
    result = PyLong_FromLong(corners);
done:
    PyBuffer_Release(&bq);
    PyBuffer_Release(&bc);
    PyBuffer_Release(&bs);
    PyBuffer_Release(&bn);
    return result;
}

static PyMethodDef methods[] = {
    {"cell_maps", cell_maps, METH_VARARGS,
     "cell_maps(quarter, width, rows, cols, threshold, cell, stats, counts) -> corners: each "
     "16 px cell's mean colour, grey statistics and FAST corner count from the quarter-size "
     "copy, as dense_mask computes them with OpenCV."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_cells_kernel",
    "A study: dense_mask.cell_maps compiled (research/cells_kernel).", -1, methods,
};

PyMODINIT_FUNC PyInit__cells_kernel(void) {
    return PyModule_Create(&module);
}
