"""The messages one processed frame produces, built one way for the live node and the bag tools.

The image outputs are their serialized bytes (:mod:`image_cdr`: one copy of the pixels, where a
message costs three), which the node publishes and the bag tools write as they are; the keypoint
clouds are messages of the classes passed in (rclpy's from sensor_msgs.msg). Either way a bag
written offline holds byte for byte what the live node publishes for the same input.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sky_filter_ros.filter import masked_image, overlay
from sky_filter_ros.filter.pipeline import FilterResult
from sky_filter_ros.ros.messages import image_cdr, image_conversion, keypoint_cloud


@dataclass(frozen=True)
class MessageTypes:
    """The message classes of the keypoint clouds (the image outputs need none)."""

    point_cloud2: type
    point_field: type


def keypoint_clouds(types: MessageTypes, header: Any, result: FilterResult,
                    with_sky: bool, with_kept: bool = True) -> tuple[Any | None, Any | None]:
    """(non-sky cloud, sky cloud), each with the input header, or None where not wanted."""
    kept = ~result.is_sky
    cloud = None
    if with_kept:
        cloud = keypoint_cloud.fill_cloud(types.point_cloud2(), types.point_field, header,
                                          result.keypoints.subset(kept),
                                          result.sky_probability[kept])
    sky = None
    if with_sky:
        sky = keypoint_cloud.fill_cloud(types.point_cloud2(), types.point_field, header,
                                        result.keypoints.subset(result.is_sky),
                                        result.sky_probability[result.is_sky])
    return cloud, sky


def debug_image(header: Any, image: Any, result: FilterResult, ms: float) -> bytes:
    """The bgr8 overlay (serialized): sky blue, kept red, FoV circle, one-line legend."""
    drawn = overlay.draw(image, result.points, result.is_sky, result.fov,
                         overlay.legend_text(result.n_kept, result.n_sky, ms))
    return image_cdr.serialized_image(header, drawn, "bgr8")


def mask_images(header: Any, usable: Any, want_usable: bool,
                want_ignore: bool) -> tuple[bytes | None, bytes | None]:
    """(``~/mask``: 255 = usable, ``~/ignore_mask``: 255 = ignore), serialized mono8 Images
    with the input header."""
    mask = image_cdr.serialized_image(header, usable, "mono8") if want_usable else None
    ignore = (image_cdr.serialized_image(header, 255 - usable, "mono8") if want_ignore
              else None)
    return mask, ignore


def image_masked(header: Any, pixels: Any, encoding: str, pipeline_image: Any,
                 result: FilterResult) -> bytes:
    """``~/image_masked``, serialized: the input with sky and out-of-view pixels smoothly
    filled, in the input's encoding; Bayer, YUV and compressed input come out as the bgr8 /
    mono8 the filter saw (filling a mosaic or shared chroma samples would mix colour
    channels). ``result``: the frame's, with its mask; its quarter-size copy of
    ``pipeline_image`` is reused when the output is made from that same array."""
    if image_conversion.keeps_own_encoding(encoding):
        source, out_encoding = pixels, encoding
    else:
        source = pipeline_image
        out_encoding = "mono8" if pipeline_image.ndim == 2 else "bgr8"
    assert result.usable is not None, "image_masked needs a result with its mask"
    reuse = result.quarter if source is pipeline_image else None
    return image_cdr.serialized_image(header, masked_image.apply(source, result.usable, reuse),
                                      out_encoding)
