"""Image / CompressedImage -> numpy for every encoding, padding and byte order."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from sky_filter_ros.image_conversion import (
    ENCODINGS,
    InputError,
    array_to_image_fields,
    compressed_to_array,
    image_to_array,
)

RNG = np.random.default_rng(3)
BGR = cv2.resize(RNG.integers(0, 255, (12, 16, 3), dtype=np.uint8), (64, 48),
                 interpolation=cv2.INTER_LINEAR)


def msg(**fields) -> SimpleNamespace:
    return SimpleNamespace(**fields)


def as_encoding(encoding: str) -> np.ndarray:
    """BGR expressed in ``encoding``'s own layout."""
    grey = cv2.cvtColor(BGR, cv2.COLOR_BGR2GRAY)
    return {
        "mono8": grey, "8UC1": grey, "mono16": grey.astype(np.uint16) * 257,
        "16UC1": grey.astype(np.uint16) * 257, "bgr8": BGR, "8UC3": BGR,
        "rgb8": BGR[:, :, ::-1], "bgra8": cv2.cvtColor(BGR, cv2.COLOR_BGR2BGRA),
        "8UC4": cv2.cvtColor(BGR, cv2.COLOR_BGR2BGRA),
        "rgba8": cv2.cvtColor(BGR, cv2.COLOR_BGR2RGBA),
    }[encoding]


def bayer(pattern: str, sixteen: bool) -> np.ndarray:
    """A Bayer mosaic of BGR for a pattern name such as rggb."""
    index = {"r": 2, "g": 1, "b": 0}
    mosaic = np.zeros(BGR.shape[:2], np.uint8)
    for k, (dy, dx) in enumerate([(0, 0), (0, 1), (1, 0), (1, 1)]):
        mosaic[dy::2, dx::2] = BGR[dy::2, dx::2, index[pattern[k]]]
    return mosaic.astype(np.uint16) * 257 if sixteen else mosaic


@pytest.mark.parametrize("encoding", [e for e in ENCODINGS if not e.startswith("bayer")])
@pytest.mark.parametrize("padding", [0, 7])
def test_round_trip_every_encoding(encoding, padding):
    fields = array_to_image_fields(as_encoding(encoding), encoding)
    if padding:
        rows = np.frombuffer(fields["data"], np.uint8).reshape(fields["height"], -1)
        padded = np.hstack([rows, np.full((rows.shape[0], padding), 99, np.uint8)])
        fields.update(step=fields["step"] + padding, data=padded.tobytes())
    out = image_to_array(msg(**fields))
    expected = as_encoding("mono8") if encoding in ("mono8", "8UC1", "mono16", "16UC1") else BGR
    np.testing.assert_array_equal(out, expected)
    assert out.dtype == np.uint8


@pytest.mark.parametrize("pattern", ["rggb", "bggr", "gbrg", "grbg"])
@pytest.mark.parametrize("sixteen", [False, True])
def test_bayer_patterns_demosaic_to_the_scene(pattern, sixteen):
    encoding = f"bayer_{pattern}{16 if sixteen else 8}"
    fields = array_to_image_fields(bayer(pattern, sixteen), encoding)
    out = image_to_array(msg(**fields))
    assert out.shape == BGR.shape
    inner = (slice(4, -4), slice(4, -4))
    error = np.abs(out[inner].astype(int) - BGR[inner].astype(int)).mean()
    swapped = np.abs(out[inner][:, :, ::-1].astype(int) - BGR[inner].astype(int)).mean()
    assert error < 12 and error < swapped  # colours land in the right channels


def test_big_endian_mono16():
    values = (np.arange(48 * 64, dtype=np.uint16).reshape(48, 64) * 21)
    m = msg(height=48, width=64, encoding="mono16", is_bigendian=1, step=128,
            data=values.astype(">u2").tobytes())
    np.testing.assert_array_equal(image_to_array(m), (values >> 8).astype(np.uint8))


def test_data_without_last_row_padding_is_accepted():
    fields = array_to_image_fields(BGR, "bgr8")
    rows = np.frombuffer(fields["data"], np.uint8).reshape(48, -1)
    padded = np.hstack([rows, np.zeros((48, 4), np.uint8)]).tobytes()[:-4]
    np.testing.assert_array_equal(image_to_array(msg(**{**fields, "step": fields["step"] + 4,
                                                        "data": padded})), BGR)


@pytest.mark.parametrize("change,kind", [
    ({"encoding": "yuv422_odd"}, "unknown_encoding"),
    ({"height": 0}, "zero_size"),
    ({"width": 0}, "zero_size"),
    ({"step": 10}, "bad_step"),
    ({"data": b"\x00" * 100}, "short_data"),
    ({"height": 5000, "width": 5000}, "too_large"),
])
def test_malformed_messages_name_their_problem(change, kind):
    fields = {**array_to_image_fields(BGR, "bgr8"), **change}
    with pytest.raises(InputError) as info:
        image_to_array(msg(**fields), max_pixels=1_000_000)
    assert info.value.kind == kind and str(info.value)


def test_compressed_jpeg_and_png():
    for ext in (".jpg", ".png"):
        ok, data = cv2.imencode(ext, BGR)
        out = compressed_to_array(msg(format=ext[1:], data=data.tobytes()))
        assert out.shape == BGR.shape
        assert np.abs(out.astype(int) - BGR.astype(int)).mean() < (8 if ext == ".jpg" else 0.01)
    with pytest.raises(InputError) as info:
        compressed_to_array(msg(format="jpeg", data=b"\xff\xd8garbage"))
    assert info.value.kind == "corrupt_compressed"
    with pytest.raises(InputError):
        compressed_to_array(msg(format="jpeg", data=b""))


def test_message_data_is_bytes():
    assert isinstance(array_to_image_fields(BGR)["data"], bytes)
