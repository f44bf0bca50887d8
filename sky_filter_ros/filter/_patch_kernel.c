/* The keypoint features' patch statistics, compiled: the pixels around each keypoint read in
 * place (patch_stats.py calls these; features.py and sharpness.py through it).
 *
 * Why C: a 2000-keypoint frame's patches are small (3x3 to 9x9 pixels) and many. In numpy
 * each statistic is a chain of whole-array passes (index arrays, gathers, integral images of
 * the whole quarter-size copy, reductions), about 2 ms a frame of the features' 6; read in
 * place they are a few hundred microseconds.
 *
 * Every function gives the bytes of its numpy twin in patch_stats.py / sharpness.py, which
 * runs where this module is not built (test/test_patch_stats.py holds them equal):
 *   - sums are of integers, so exact in any order;
 *   - the means and standard deviations are the same IEEE operations in the same order and
 *     precision (float64 for the box statistics, float32 for the gathered ones), built with
 *     -ffp-contract=off so that no compiler fuses a multiply and an add (as aarch64's would).
 *
 * Plain C and the CPython buffer protocol only (no numpy headers), built like _forest_kernel;
 * its arrays checked as every kernel's are (_kernel_buffers.h).
 */
#include "_kernel_buffers.h"

#include <math.h>
#include <stdint.h>

/* a buffer of ``kind``: 'B' uint8, 'q' int64, 'd' float64, 'f' float32 */
static int take(PyObject *object, Py_buffer *view, char kind, int writable, const char *function,
                const char *name) {
    const char format[2] = {kind, 0};
    const Py_ssize_t itemsize = kind == 'B' ? 1 : kind == 'f' ? 4 : 8;
    return kernel_buffer(object, view, format, itemsize, writable, function, name);
}

static void release(Py_buffer *views, int n) {
    for (int i = 0; i < n; i++) {
        PyBuffer_Release(&views[i]);
    }
}

/* the buffers of one call, taken in order; on failure those taken are released */
static int take_all(PyObject **objects, Py_buffer *views, const char *kinds,
                    const char *writable, const char *function, const char **names, int n) {
    for (int i = 0; i < n; i++) {
        if (take(objects[i], &views[i], kinds[i], writable[i] == 'w', function, names[i])) {
            release(views, i);
            return -1;
        }
    }
    return 0;
}

static inline Py_ssize_t clamp(Py_ssize_t v, Py_ssize_t low, Py_ssize_t high) {
    return v < low ? low : (v > high ? high : v);
}

/* box_stats(image, height, width, channels, xs, ys, radius, mean, std, stride, column):
 * the mean and standard deviation of every channel in the (2r+1)^2 box around each pixel
 * (xs[i], ys[i]), the box clipped at the image's border; written as float64 into columns
 * column .. column + channels - 1 of the (N, stride) arrays mean and std. */
static PyObject *box_stats(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *o[5];
    Py_ssize_t height, width, channels, radius, stride, column;
    if (!PyArg_ParseTuple(args, "OnnnOOnOOnn", &o[0], &height, &width, &channels, &o[1], &o[2],
                          &radius, &o[3], &o[4], &stride, &column)) {
        return NULL;
    }
    static const char *names[] = {"image", "xs", "ys", "mean", "std"};
    Py_buffer v[5];
    if (take_all(o, v, "Bqqdd", "rrrww", "box_stats", names, 5)) {
        return NULL;
    }
    const Py_ssize_t n = v[1].len / 8;
    if (height < 1 || width < 1 || channels < 1 || channels > 16 || radius < 0 ||
        v[0].len != height * width * channels || v[2].len != v[1].len ||
        column < 0 || column + channels > stride || v[3].len != n * stride * 8 ||
        v[4].len != v[3].len) {
        release(v, 5);
        PyErr_SetString(PyExc_ValueError, "box_stats: the arrays do not match the sizes given");
        return NULL;
    }
    const uint8_t *image = v[0].buf;
    const int64_t *xs = v[1].buf, *ys = v[2].buf;
    double *mean = v[3].buf, *std = v[4].buf;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < n; i++) {
        const Py_ssize_t x = clamp((Py_ssize_t)xs[i], 0, width - 1);
        const Py_ssize_t y = clamp((Py_ssize_t)ys[i], 0, height - 1);
        const Py_ssize_t x0 = x - radius < 0 ? 0 : x - radius;
        const Py_ssize_t x1 = x + radius + 1 > width ? width : x + radius + 1;
        const Py_ssize_t y0 = y - radius < 0 ? 0 : y - radius;
        const Py_ssize_t y1 = y + radius + 1 > height ? height : y + radius + 1;
        int64_t sums[16] = {0}, squares[16] = {0};
        for (Py_ssize_t r = y0; r < y1; r++) {
            const uint8_t *p = image + (r * width + x0) * channels;
            for (Py_ssize_t c = x0; c < x1; c++, p += channels) {
                for (Py_ssize_t ch = 0; ch < channels; ch++) {
                    const int64_t value = p[ch];
                    sums[ch] += value;
                    squares[ch] += value * value;
                }
            }
        }
        const double count = (double)((x1 - x0) * (y1 - y0));
        for (Py_ssize_t ch = 0; ch < channels; ch++) {
            const double m = (double)sums[ch] / count;
            const double variance = (double)squares[ch] / count - m * m;
            mean[i * stride + column + ch] = m;
            std[i * stride + column + ch] = sqrt(variance < 0.0 ? 0.0 : variance);
        }
    }
    Py_END_ALLOW_THREADS
    release(v, 5);
    Py_RETURN_NONE;
}

/* gather(image, height, width, xs, ys, radius, patch): the (2r+1)^2 pixels of the 3-channel
 * image around each (xs[i], ys[i]), row by row, each coordinate clamped into the image (the
 * border pixels repeat), into patch, (N, (2r+1)^2, 3) uint8. */
static PyObject *gather(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *o[4];
    Py_ssize_t height, width, radius;
    if (!PyArg_ParseTuple(args, "OnnOOnO", &o[0], &height, &width, &o[1], &o[2], &radius,
                          &o[3])) {
        return NULL;
    }
    static const char *names[] = {"image", "xs", "ys", "patch"};
    Py_buffer v[4];
    if (take_all(o, v, "BqqB", "rrrw", "gather", names, 4)) {
        return NULL;
    }
    const Py_ssize_t n = v[1].len / 8, side = 2 * radius + 1;
    if (height < 1 || width < 1 || radius < 0 || radius > 64 ||
        v[0].len != height * width * 3 || v[2].len != v[1].len ||
        v[3].len != n * side * side * 3) {
        release(v, 4);
        PyErr_SetString(PyExc_ValueError, "gather: the arrays do not match the sizes given");
        return NULL;
    }
    const uint8_t *image = v[0].buf;
    const int64_t *xs = v[1].buf, *ys = v[2].buf;
    uint8_t *out = v[3].buf;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < n; i++) {
        for (Py_ssize_t dy = -radius; dy <= radius; dy++) {
            const Py_ssize_t r = clamp((Py_ssize_t)ys[i] + dy, 0, height - 1);
            for (Py_ssize_t dx = -radius; dx <= radius; dx++, out += 3) {
                const Py_ssize_t c = clamp((Py_ssize_t)xs[i] + dx, 0, width - 1);
                memcpy(out, image + (r * width + c) * 3, 3);
            }
        }
    }
    Py_END_ALLOW_THREADS
    release(v, 4);
    Py_RETURN_NONE;
}

/* patch_stats(patch, pixels, mean, std, stride, column): the mean and standard deviation of
 * each of the 3 channels over each keypoint's ``pixels`` gathered pixels (patch: (N, pixels,
 * 3) uint8), in float32 as numpy computes them (sums, then / pixels, then the square root of
 * the mean square less the squared mean, never below 0), into columns column .. column + 2 of
 * the (N, stride) float32 arrays mean and std. */
static PyObject *patch_stats(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *o[3];
    Py_ssize_t pixels, stride, column;
    if (!PyArg_ParseTuple(args, "OnOOnn", &o[0], &pixels, &o[1], &o[2], &stride, &column)) {
        return NULL;
    }
    static const char *names[] = {"patch", "mean", "std"};
    Py_buffer v[3];
    if (take_all(o, v, "Bff", "rww", "patch_stats", names, 3)) {
        return NULL;
    }
    const Py_ssize_t n = pixels > 0 ? v[0].len / (pixels * 3) : 0;
    /* at most 256 pixels: numpy's float32 sums of squares are exact (below 2^24) only so far */
    if (pixels < 1 || pixels > 256 || v[0].len != n * pixels * 3 || column < 0 ||
        column + 3 > stride || v[1].len != n * stride * 4 || v[2].len != v[1].len) {
        release(v, 3);
        PyErr_SetString(PyExc_ValueError, "patch_stats: the arrays do not match the sizes "
                        "given");
        return NULL;
    }
    const uint8_t *patch = v[0].buf;
    float *mean = v[1].buf, *std = v[2].buf;
    const float k = (float)pixels;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < n; i++) {
        const uint8_t *p = patch + i * pixels * 3;
        int64_t sums[3] = {0, 0, 0}, squares[3] = {0, 0, 0};
        for (Py_ssize_t j = 0; j < pixels; j++, p += 3) {
            for (int ch = 0; ch < 3; ch++) {
                sums[ch] += p[ch];
                squares[ch] += (int64_t)p[ch] * p[ch];
            }
        }
        for (int ch = 0; ch < 3; ch++) {
            const float m = (float)sums[ch] / k;
            const float variance = (float)squares[ch] / k - m * m;
            mean[i * stride + column + ch] = m;
            std[i * stride + column + ch] = sqrtf(variance < 0.0f ? 0.0f : variance);
        }
    }
    Py_END_ALLOW_THREADS
    release(v, 3);
    Py_RETURN_NONE;
}

/* edge_sums(grey, height, width, xs, ys, gradient_sum, gradient_max, laplacian_sum): around
 * each (xs[i], ys[i]) of the grey frame, which must lie 4 pixels or more inside it: the sum
 * and the largest of |Sobel x| + |Sobel y| (3x3) over the 7x7 pixels around it, and the sum
 * of |Laplacian| (4-neighbour) over the 3x3 pixels around it; int64 each. */
static PyObject *edge_sums(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *o[6];
    Py_ssize_t height, width;
    if (!PyArg_ParseTuple(args, "OnnOOOOO", &o[0], &height, &width, &o[1], &o[2], &o[3], &o[4],
                          &o[5])) {
        return NULL;
    }
    static const char *names[] = {"grey", "xs", "ys", "gradient_sum", "gradient_max",
                                  "laplacian_sum"};
    Py_buffer v[6];
    if (take_all(o, v, "Bqqqqq", "rrrwww", "edge_sums", names, 6)) {
        return NULL;
    }
    const Py_ssize_t n = v[1].len / 8;
    int bad = height < 9 || width < 9 || v[0].len != height * width || v[2].len != v[1].len ||
              v[3].len != v[1].len || v[4].len != v[1].len || v[5].len != v[1].len;
    const int64_t *xs = v[1].buf, *ys = v[2].buf;
    for (Py_ssize_t i = 0; !bad && i < n; i++) {
        bad = xs[i] < 4 || xs[i] > width - 5 || ys[i] < 4 || ys[i] > height - 5;
    }
    if (bad) {
        release(v, 6);
        PyErr_SetString(PyExc_ValueError, "edge_sums: the arrays do not match the sizes given, "
                        "or a point lies nearer the border than 4 pixels");
        return NULL;
    }
    const uint8_t *grey = v[0].buf;
    int64_t *gsum = v[3].buf, *gmax = v[4].buf, *lsum = v[5].buf;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < n; i++) {
        int64_t total = 0, largest = 0, laplacian = 0;
        for (Py_ssize_t r = ys[i] - 3; r <= ys[i] + 3; r++) {
            const uint8_t *up = grey + (r - 1) * width, *row = grey + r * width,
                          *down = grey + (r + 1) * width;
            for (Py_ssize_t c = xs[i] - 3; c <= xs[i] + 3; c++) {
                const int gx = (up[c + 1] + 2 * row[c + 1] + down[c + 1]) -
                               (up[c - 1] + 2 * row[c - 1] + down[c - 1]);
                const int gy = (down[c - 1] + 2 * down[c] + down[c + 1]) -
                               (up[c - 1] + 2 * up[c] + up[c + 1]);
                const int g = (gx < 0 ? -gx : gx) + (gy < 0 ? -gy : gy);
                total += g;
                largest = g > largest ? g : largest;
                if (r >= ys[i] - 1 && r <= ys[i] + 1 && c >= xs[i] - 1 && c <= xs[i] + 1) {
                    const int l = up[c] + down[c] + row[c - 1] + row[c + 1] - 4 * row[c];
                    laplacian += l < 0 ? -l : l;
                }
            }
        }
        gsum[i] = total;
        gmax[i] = largest;
        lsum[i] = laplacian;
    }
    Py_END_ALLOW_THREADS
    release(v, 6);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"box_stats", box_stats, METH_VARARGS,
     "box_stats(image, height, width, channels, xs, ys, radius, mean, std, stride, column): "
     "per-channel mean and std (float64) of the clipped box around each pixel."},
    {"gather", gather, METH_VARARGS,
     "gather(image, height, width, xs, ys, radius, patch): the clamped (2r+1)^2 pixels of a "
     "3-channel uint8 image around each pixel."},
    {"patch_stats", patch_stats, METH_VARARGS,
     "patch_stats(patch, pixels, mean, std, stride, column): per-channel mean and std "
     "(float32) of each gathered patch."},
    {"edge_sums", edge_sums, METH_VARARGS,
     "edge_sums(grey, height, width, xs, ys, gradient_sum, gradient_max, laplacian_sum): "
     "Sobel magnitude sum and maximum over 7x7, |Laplacian| sum over 3x3, per point."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_patch_kernel",
    "The compiled patch statistics of sky_filter_ros.filter.patch_stats (optional).", -1,
    methods,
};

PyMODINIT_FUNC PyInit__patch_kernel(void) {
    return PyModule_Create(&module);
}
