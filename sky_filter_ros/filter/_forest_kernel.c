/* The forest walk of model.TreeEnsemble.predict_proba, compiled: the one per-frame step of the
 * keypoint route and the mask that numpy cannot vectorise well (a chain of dependent gathers).
 *
 * Why C: numpy walks all samples one tree level at a time (0.9-1.0 ns a node visit, with a
 * temporary array per level); this walks each tree for eight samples at once, whose
 * independent load chains overlap in the CPU (0.25 ns a visit): 1.9 ms -> 0.5 ms for 2000
 * keypoints through 32 trees of depth 6. It reads the complete-tree layout the numpy path
 * walks (TreeEnsemble.complete_layout) and gives the same leaf sums bit for bit: the same
 * float32 comparisons and the trees' leaf values added in the same order.
 *
 * Plain C and the CPython buffer protocol only (no numpy headers), so it builds with the
 * standard toolchain (colcon on a robot: python3-dev; pip here), and the package works without
 * it: model.py falls back to the numpy walk when this module is not built. Its arrays are checked
 * as every kernel's are (_kernel_buffers.h).
 */
#include "_kernel_buffers.h"

#include <stdint.h>

/* samples walked together through one tree: enough independent chains to hide the latency of
 * a gather chain, few enough to stay in registers */
#define LANES 8

typedef struct {
    Py_buffer view;
    int held;
} Buffer;

static int take(PyObject *object, Buffer *b, const char *format, Py_ssize_t item, int writable,
                const char *name) {
    if (kernel_buffer(object, &b->view, format, item, writable, "leaf_sums", name)) {
        return -1;
    }
    b->held = 1;
    return 0;
}

static void release(Buffer *b) {
    if (b->held) {
        PyBuffer_Release(&b->view);
        b->held = 0;
    }
}

/* leaf_sums(xt, feature, threshold, value, base, depth, out)
 *   xt: (F, N) float32, feature-major (row f holds feature f of every sample);
 *   feature, threshold, value: the complete layout's slots (int32, float32, float64), each
 *   tree 2**(depth+1) slots from its base; base: (T,) int32; out: (N,) float64, written with
 *   the sum over trees of each sample's leaf value. */
static PyObject *leaf_sums(PyObject *self, PyObject *args) {
    PyObject *ox, *of, *ot, *ov, *ob, *oo;
    int depth;
    if (!PyArg_ParseTuple(args, "OOOOOiO", &ox, &of, &ot, &ov, &ob, &depth, &oo)) {
        return NULL;
    }
    Buffer bx = {0}, bf = {0}, bt = {0}, bv = {0}, bb = {0}, bo = {0};
    PyObject *result = NULL;
    if (take(ox, &bx, "f", 4, 0, "xt") || take(of, &bf, "i", 4, 0, "feature") ||
        take(ot, &bt, "f", 4, 0, "threshold") || take(ov, &bv, "d", 8, 0, "value") ||
        take(ob, &bb, "i", 4, 0, "base") || take(oo, &bo, "d", 8, 1, "out")) {
        goto done;
    }
    const Py_ssize_t n = bo.view.len / 8, trees = bb.view.len / 4, slots = bf.view.len / 4;
    const Py_ssize_t per_tree = (depth >= 0 && depth < 30) ? ((Py_ssize_t)2 << depth) : -1;
    if (n == 0 || bx.view.len % (4 * n) != 0 || per_tree < 0 || bt.view.len / 4 != slots ||
        bv.view.len / 8 != slots) {
        PyErr_SetString(PyExc_ValueError, "leaf_sums: array sizes do not match");
        goto done;
    }
    const Py_ssize_t n_features = bx.view.len / (4 * n);
    const float *x = bx.view.buf, *threshold = bt.view.buf;
    const int32_t *feature = bf.view.buf, *base = bb.view.buf;
    const double *value = bv.view.buf;
    double *out = bo.view.buf;
    /* every slot a walk can reach must lie in the arrays and read a feature of xt */
    for (Py_ssize_t t = 0; t < trees; t++) {
        if (base[t] < 0 || base[t] + per_tree > slots) {
            PyErr_SetString(PyExc_ValueError, "leaf_sums: a tree lies outside the layout");
            goto done;
        }
    }
    for (Py_ssize_t s = 0; s < slots; s++) {
        if (feature[s] < 0 || feature[s] >= n_features) {
            PyErr_SetString(PyExc_ValueError, "leaf_sums: a node reads a feature xt lacks");
            goto done;
        }
    }
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < n; i++) {
        out[i] = 0.0;
    }
    for (Py_ssize_t t = 0; t < trees; t++) {
        const int32_t b = base[t];
        Py_ssize_t i = 0;
        /* the root is slot b + 1, the children of slot s are 2s - b and 2s - b + 1; a leaf
         * above the last level repeats to its left child with threshold +inf */
        for (; i + LANES <= n; i += LANES) {
            int32_t slot[LANES];
            for (int k = 0; k < LANES; k++) {
                slot[k] = b + 1;
            }
            for (int level = 0; level < depth; level++) {
                for (int k = 0; k < LANES; k++) {
                    const int32_t s = slot[k];
                    slot[k] = 2 * s - b + (x[(Py_ssize_t)feature[s] * n + i + k] > threshold[s]);
                }
            }
            for (int k = 0; k < LANES; k++) {
                out[i + k] += value[slot[k]];
            }
        }
        for (; i < n; i++) {
            int32_t s = b + 1;
            for (int level = 0; level < depth; level++) {
                s = 2 * s - b + (x[(Py_ssize_t)feature[s] * n + i] > threshold[s]);
            }
            out[i] += value[s];
        }
    }
    Py_END_ALLOW_THREADS
    result = Py_None;
    Py_INCREF(result);
done:
    release(&bx);
    release(&bf);
    release(&bt);
    release(&bv);
    release(&bb);
    release(&bo);
    return result;
}

static PyMethodDef methods[] = {
    {"leaf_sums", leaf_sums, METH_VARARGS,
     "leaf_sums(xt, feature, threshold, value, base, depth, out): each sample's leaf values "
     "summed over the trees of a complete-layout forest, into out (float64)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_forest_kernel",
    "The compiled forest walk of sky_filter_ros.filter.model (optional).", -1, methods,
};

PyMODINIT_FUNC PyInit__forest_kernel(void) {
    return PyModule_Create(&module);
}
