/* The masked image's last step, compiled: each pixel of an 8-bit frame mixed with its fill by
 * the fill's weight, in one pass (masked_image.apply).
 *
 * Why C: OpenCV's blendLinear takes float weights per pixel and costs 3-5 ms on a 1280x966
 * BGR frame on one core, plus a float weight map and its complement made first (0.6 ms). This
 * is the same mix in integers, one read of each input and one write, and a plain copy for the
 * runs of pixels all kept or all deep in the fill: 0.6-1.5 ms on real frames' masks.
 *
 *     out = (image * (255 - w) + fill * w + 127) / 255    (integer division)
 *
 * exact in 16 bits (at most 65152); w = 0 gives the image's own pixel, w = 255 the fill.
 * masked_image.py computes the same formula in numpy where this module is not built, so both
 * give the same bytes (test/test_masks.py holds them equal).
 *
 * Plain C and the CPython buffer protocol only (no numpy headers), built like _forest_kernel;
 * its arrays checked as every kernel's are (_kernel_buffers.h).
 */
#include "_kernel_buffers.h"

#include <stdint.h>
#include <string.h>

static int take(PyObject *object, Py_buffer *view, int writable, const char *name) {
    return kernel_buffer(object, view, "B", 1, writable, "blend", name);
}

/* floor(t / 255) for t < 65536 without a division (exact over that range), in 16 bits so that
 * the compiler vectorises the loop on the baseline instruction set */
static inline uint16_t div255(uint16_t t) {
    return (uint16_t)((t + 1u + (t >> 8)) >> 8);
}

static inline uint8_t mix(uint16_t image, uint16_t fill, uint16_t w) {
    return (uint8_t)div255((uint16_t)(image * (255u - w) + fill * w + 127u));
}

/* pixels judged together: where all of a run's weights are 0 (kept) or 255 (deep in the fill),
 * as most are, the run is a plain copy of the image or the fill */
#define RUN 64

/* the mix of one run of pixels, its weights first repeated for each channel so that the mix
 * runs over plain bytes */
static inline void mix_run(const uint8_t *image, const uint8_t *fill, const uint8_t *weight,
                           uint8_t *out, Py_ssize_t pixels, Py_ssize_t channels) {
    uint8_t spread[RUN * 64];
    if (channels == 1) {
        memcpy(spread, weight, (size_t)pixels);
    } else if (channels == 3) {
        for (Py_ssize_t i = 0; i < pixels; i++) {
            spread[3 * i] = spread[3 * i + 1] = spread[3 * i + 2] = weight[i];
        }
    } else {
        for (Py_ssize_t i = 0; i < pixels; i++) {
            memset(spread + i * channels, weight[i], (size_t)channels);
        }
    }
    const Py_ssize_t bytes = pixels * channels;
    for (Py_ssize_t j = 0; j < bytes; j++) {
        out[j] = mix(image[j], fill[j], spread[j]);
    }
}

/* blend(image, fill, weight, out, channels): weight holds N bytes, image, fill and out each
 * N * channels; out may be image itself (in place), never a part of fill. */
static PyObject *blend(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *oi, *of, *ow, *oo;
    Py_ssize_t channels;
    if (!PyArg_ParseTuple(args, "OOOOn", &oi, &of, &ow, &oo, &channels)) {
        return NULL;
    }
    Py_buffer bi, bf, bw, bo;
    if (take(oi, &bi, 0, "image")) {
        return NULL;
    }
    if (take(of, &bf, 0, "fill")) {
        PyBuffer_Release(&bi);
        return NULL;
    }
    if (take(ow, &bw, 0, "weight")) {
        PyBuffer_Release(&bi);
        PyBuffer_Release(&bf);
        return NULL;
    }
    if (take(oo, &bo, 1, "out")) {
        PyBuffer_Release(&bi);
        PyBuffer_Release(&bf);
        PyBuffer_Release(&bw);
        return NULL;
    }
    PyObject *result = NULL;
    const Py_ssize_t n = bw.len, len = bi.len;
    if (channels < 1 || channels > 64) {
        PyErr_SetString(PyExc_ValueError, "blend: channels must be 1 to 64");
        goto done;
    }
    if (len != n * channels || bf.len != len || bo.len != len) {
        PyErr_SetString(PyExc_ValueError, "blend: image, fill and out must hold the same "
                        "pixels as weight, each with the given channels");
        goto done;
    }
    const uint8_t *image = bi.buf, *fill = bf.buf, *weight = bw.buf;
    uint8_t *out = bo.buf;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t p = 0; p < n; p += RUN) {
        const Py_ssize_t pixels = (n - p < RUN) ? n - p : RUN, at = p * channels;
        unsigned any = 0, all = 255;
        for (Py_ssize_t i = 0; i < pixels; i++) {
            any |= weight[p + i];
            all &= weight[p + i];
        }
        if (any == 0) {
            if (out != image) {
                memcpy(out + at, image + at, (size_t)(pixels * channels));
            }
        } else if (all == 255) {
            memcpy(out + at, fill + at, (size_t)(pixels * channels));
        } else {
            /* the usual channel counts as constants, so that each gets its own unrolled loop */
            if (channels == 3) {
                mix_run(image + at, fill + at, weight + p, out + at, pixels, 3);
            } else if (channels == 1) {
                mix_run(image + at, fill + at, weight + p, out + at, pixels, 1);
            } else {
                mix_run(image + at, fill + at, weight + p, out + at, pixels, channels);
            }
        }
    }
    Py_END_ALLOW_THREADS
    result = Py_None;
    Py_INCREF(result);
done:
    PyBuffer_Release(&bi);
    PyBuffer_Release(&bf);
    PyBuffer_Release(&bw);
    PyBuffer_Release(&bo);
    return result;
}

static PyMethodDef methods[] = {
    {"blend", blend, METH_VARARGS,
     "blend(image, fill, weight, out, channels): out = (image * (255 - w) + fill * w + 127) // 255 per "
     "pixel and channel, all uint8, weight one value per pixel."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_blend_kernel",
    "The compiled blend of sky_filter_ros.filter.masked_image (optional).", -1, methods,
};

PyMODINIT_FUNC PyInit__blend_kernel(void) {
    return PyModule_Create(&module);
}
