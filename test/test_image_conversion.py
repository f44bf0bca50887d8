"""Image / CompressedImage -> numpy for every encoding, padding and byte order."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from helpers import yuv_layout

from sky_filter_ros.ros.messages.image_conversion import (
    ENCODINGS,
    InputError,
    array_to_image_fields,
    compressed_to_array,
    fill_image,
    image_to_array,
    keeps_own_encoding,
)

RNG = np.random.default_rng(3)
BGR = cv2.resize(RNG.integers(0, 255, (12, 16, 3), dtype=np.uint8), (64, 48),
                 interpolation=cv2.INTER_LINEAR)


def msg(**fields) -> SimpleNamespace:
    return SimpleNamespace(**fields)


YUV = ("uyvy", "yuv422", "yuyv", "yuv422_yuy2", "nv21")
#: a scene whose colour is constant over 2x2 blocks, so 4:2:2 and 4:2:0 chroma lose nothing
BLOCKS = np.repeat(np.repeat(BGR[::2, ::2], 2, axis=0), 2, axis=1)


def as_encoding(encoding: str) -> np.ndarray:
    """BGR expressed in ``encoding``'s own layout (16-bit ones with each byte the 8-bit value,
    so that their top byte gives it back)."""
    grey = cv2.cvtColor(BGR, cv2.COLOR_BGR2GRAY)
    eight = {
        "mono8": grey, "8UC1": grey, "bgr8": BGR, "8UC3": BGR, "rgb8": BGR[:, :, ::-1],
        "bgra8": cv2.cvtColor(BGR, cv2.COLOR_BGR2BGRA),
        "8UC4": cv2.cvtColor(BGR, cv2.COLOR_BGR2BGRA),
        "rgba8": cv2.cvtColor(BGR, cv2.COLOR_BGR2RGBA),
    }
    sixteen = {"mono16": "mono8", "16UC1": "8UC1", "bgr16": "bgr8", "rgb16": "rgb8",
               "16UC3": "8UC3", "bgra16": "bgra8", "rgba16": "rgba8", "16UC4": "8UC4"}
    if encoding in sixteen:
        return eight[sixteen[encoding]].astype(np.uint16) * 257
    return eight[encoding]


def bayer(pattern: str, sixteen: bool) -> np.ndarray:
    """A Bayer mosaic of BGR for a pattern name such as rggb."""
    index = {"r": 2, "g": 1, "b": 0}
    mosaic = np.zeros(BGR.shape[:2], np.uint8)
    for k, (dy, dx) in enumerate([(0, 0), (0, 1), (1, 0), (1, 1)]):
        mosaic[dy::2, dx::2] = BGR[dy::2, dx::2, index[pattern[k]]]
    return mosaic.astype(np.uint16) * 257 if sixteen else mosaic


@pytest.mark.parametrize("encoding", [e for e in ENCODINGS
                                      if not e.startswith("bayer") and e not in YUV])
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


@pytest.mark.parametrize("encoding", YUV)
@pytest.mark.parametrize("padding", [0, 6])
def test_yuv_encodings_decode_to_the_scene(encoding, padding):
    fields = array_to_image_fields(yuv_layout(BLOCKS, encoding), encoding)
    assert (fields["height"], fields["width"]) == BLOCKS.shape[:2]
    if padding:  # every row of either plane has step bytes
        rows = np.frombuffer(fields["data"], np.uint8).reshape(-1, fields["step"])
        padded = np.hstack([rows, np.full((rows.shape[0], padding), 99, np.uint8)])
        fields.update(step=fields["step"] + padding, data=padded.tobytes())
    out = image_to_array(msg(**fields))
    assert out.shape == BLOCKS.shape and out.dtype == np.uint8
    error = np.abs(out.astype(int) - BLOCKS.astype(int))
    assert error.max() <= 2  # the 8-bit rounding of Y, U and V
    swapped = np.abs(out[:, :, ::-1].astype(int) - BLOCKS.astype(int)).mean()
    assert swapped > 10 * error.mean()  # U and V where they belong
    # the old names are the new ones, byte for byte
    alias = {"yuv422": "uyvy", "yuv422_yuy2": "yuyv"}.get(encoding)
    if alias:
        np.testing.assert_array_equal(
            out, image_to_array(msg(**array_to_image_fields(yuv_layout(BLOCKS, alias), alias))))


@pytest.mark.parametrize("encoding", YUV)
def test_yuv_is_read_as_limited_range(encoding):
    """Y 16 is black and Y 235 white (full-range decoding would give 16 and 235): exactly."""
    neutral = np.full((2, 4), 128, np.uint8)  # U = V = 128: no colour
    for luma, value in ((16, 0), (235, 255), (126, 128)):
        y = np.full((2, 4), luma, np.uint8)
        if encoding == "nv21":
            layout = np.vstack([y, neutral[:1]])
        else:
            layout = np.stack((neutral, y) if encoding in ("uyvy", "yuv422") else (y, neutral),
                              axis=-1)
        out = image_to_array(msg(**array_to_image_fields(layout, encoding)))
        np.testing.assert_array_equal(out, np.full((2, 4, 3), value, np.uint8))


@pytest.mark.parametrize("encoding,height,width,kind", [
    ("yuyv", 4, 5, "odd_size"), ("uyvy", 4, 5, "odd_size"), ("nv21", 5, 4, "odd_size"),
    ("nv21", 4, 3, "odd_size"), ("nv21", 4, 4, "short_data"),
])
def test_yuv_sizes_its_chroma_layout_cannot_have(encoding, height, width, kind):
    m = msg(height=height, width=width, encoding=encoding, is_bigendian=0,
            step=width * (1 if encoding == "nv21" else 2), data=bytes(2 * height * width))
    if kind == "short_data":  # a luma plane alone, without its chroma
        m.data = bytes(height * width)
    with pytest.raises(InputError) as info:
        image_to_array(m)
    assert info.value.kind == kind and encoding in str(info.value)


def test_which_encodings_the_masked_image_keeps():
    kept = {e for e in ENCODINGS if keeps_own_encoding(e)}
    assert {"mono8", "mono16", "bgr8", "rgb8", "rgba8", "rgb16", "bgra16", "16UC3"} <= kept
    assert not kept & {*YUV, "bayer_rggb8", "bayer_grbg16"}
    assert not keeps_own_encoding("compressed")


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


def test_message_data_is_an_array_the_message_keeps_as_it_is():
    """Image.data as array.array('B'), which rosidl's setter keeps without testing each byte in
    Python (430 ms a 1280x966 frame given as bytes with ROS_PYTHON_CHECK_FIELDS=1)."""
    import array

    from sensor_msgs.msg import Image

    data = array_to_image_fields(BGR)["data"]
    assert isinstance(data, array.array) and data.typecode == "B"
    assert data.tobytes() == BGR.tobytes()
    checked = fill_image(Image(check_fields=True), BGR)
    assert isinstance(checked.data, array.array)
    np.testing.assert_array_equal(image_to_array(checked), BGR)
    sixteen = array_to_image_fields((BGR[:, :, 0].astype(np.uint16) * 257), "mono16")["data"]
    assert sixteen.tobytes() == (BGR[:, :, 0].astype("<u2") * 257).tobytes()


def test_a_bgr8_frame_is_the_pipelines_array_itself():
    """The masked image reuses the pipeline's quarter-size copy only when its source is the
    very array the pipeline read (frame_outputs.image_masked): a bgr8 frame must not be
    copied on the way in, nor an rgb8 one pass as its own BGR conversion."""
    from sky_filter_ros.ros.messages.image_conversion import decode_message

    image, pixels, encoding = decode_message(msg(**array_to_image_fields(BGR)), False, 10**6)
    assert encoding == "bgr8" and image is pixels and np.array_equal(image, BGR)
    rgb = np.ascontiguousarray(BGR[:, :, ::-1])
    image, pixels, _ = decode_message(msg(**array_to_image_fields(rgb, "rgb8")), False, 10**6)
    assert image is not pixels and np.array_equal(image, BGR)
