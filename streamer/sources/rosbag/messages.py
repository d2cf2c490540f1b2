"""Messages of a ROS bag: header stamps read in place, and sensor_msgs/Image and CompressedImage decoded to
RGB and depth in metres."""

from __future__ import annotations

import struct

import cv2
import numpy as np

from streamer.errors import FrameError
from streamer.sources.images import _damage

IMAGE, COMPRESSED = "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"
DEPTH_SCALE = 1000.0  # 16UC1: millimetres
# encoding → (channels, conversion to RGB)
COLOUR_ENCODINGS = {"rgb8": (3, None), "bgr8": (3, cv2.COLOR_BGR2RGB), "rgba8": (4, cv2.COLOR_RGBA2RGB),
                    "bgra8": (4, cv2.COLOR_BGRA2RGB), "mono8": (1, cv2.COLOR_GRAY2RGB)}
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")


def header_stamp(raw, ros2: bool) -> int:
    """The header stamp (ns) of a serialized message that starts with a std_msgs/Header, read in place so
    that indexing keeps no image data. ROS 1: `uint32 seq, uint32 sec, uint32 nsec`, little-endian;
    ROS 2 (CDR): a 4-byte encapsulation header (second byte 1: little-endian, 0: big), `int32 sec,
    uint32 nanosec`."""
    if ros2:
        sec, nsec = struct.unpack_from("<iI" if raw[1] else ">iI", raw, 4)
    else:
        sec, nsec = struct.unpack_from("<II", raw, 4)
    return sec * 1_000_000_000 + nsec


def stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _pixels(msg, dtype, channels: int, where: str) -> np.ndarray:
    """The pixels of a sensor_msgs/Image as (H, W[, C]) of `dtype` (a view of the message's data)."""
    h, w, step, data = int(msg.height), int(msg.width), int(msg.step), msg.data
    row = w * channels * np.dtype(dtype).itemsize
    if h <= 0 or w <= 0 or step < row or data.size < step * h:
        raise FrameError(f"{where}: a {w}x{h} {msg.encoding} image needs {row} bytes a row, the message has "
                         f"step {step} and {data.size} bytes")
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    pixels = data[:step * h].reshape(h, step)[:, :row].view(dt)
    return pixels.reshape(h, w, channels) if channels > 1 else pixels


def decode_colour(msg, msgtype: str, where: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB from a sensor_msgs/Image or CompressedImage (JPEG or PNG)."""
    if msgtype == COMPRESSED:
        data = msg.data.tobytes()
        damage = _damage(data)
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data and not damage else None
        if image is None:
            raise FrameError(f"{where}: cannot decode the compressed image ({damage or f'format {msg.format!r}'})")
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    if msg.encoding not in COLOUR_ENCODINGS:
        raise FrameError(f"{where}: colour encoding {msg.encoding!r}, expected one of {', '.join(COLOUR_ENCODINGS)}")
    channels, code = COLOUR_ENCODINGS[msg.encoding]
    pixels = np.ascontiguousarray(_pixels(msg, np.uint8, channels, where))
    return pixels.copy() if code is None else cv2.cvtColor(pixels, code)


def decode_depth(msg, msgtype: str, where: str) -> np.ndarray:
    """(H, W) float32 metres (0 or NaN: no depth) from a 16UC1 (mm) or 32FC1 (m) sensor_msgs/Image, or a
    CompressedImage: `compressedDepth` (a 12-byte header, then a PNG) or a plain 16-bit PNG (mm)."""
    if msgtype == COMPRESSED:
        return _decode_compressed_depth(msg, where)
    if msg.encoding in ("16UC1", "mono16"):
        return _pixels(msg, np.uint16, 1, where).astype(np.float32) / np.float32(DEPTH_SCALE)
    if msg.encoding == "32FC1":
        depth = _pixels(msg, np.float32, 1, where).astype(np.float32)
        depth[~np.isfinite(depth)] = np.nan
        return depth
    raise FrameError(f"{where}: depth encoding {msg.encoding!r}, expected 16UC1 (millimetres) or 32FC1 (metres)")


def _decode_compressed_depth(msg, where: str) -> np.ndarray:
    data, fmt = msg.data.tobytes(), msg.format.lower()
    header, png = (data[:12], data[12:]) if "compresseddepth" in fmt else (b"", data)
    raw = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED) if png.startswith(b"\x89PNG") else None
    if raw is None or raw.ndim != 2 or raw.dtype != np.uint16:
        raise FrameError(f"{where}: cannot decode the compressed depth (format {msg.format!r}; expected a "
                         "16-bit PNG)")
    if fmt.startswith("32fc1"):
        # compressed_depth_image_transport stores 32FC1 as quantized inverse depth: d = A / (v - B), 0 = none
        _, a, b = struct.unpack("<iff", header)
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.float32(a) / (raw.astype(np.float32) - np.float32(b))
        return np.where(raw > 0, depth, np.nan).astype(np.float32)
    return raw.astype(np.float32) / np.float32(DEPTH_SCALE)
