"""Phantom ``.cine`` files (Vision Research high-speed cameras), read without extra packages.

A ``.cine`` file is little-endian and starts with three fixed structures, followed by an array of
64-bit pointers to the images:

========================  ============  ==========================================================
structure                 where         what cavilib uses
========================  ============  ==========================================================
CINEFILEHEADER (44 B)     0             ``Type`` ("CI"), ``Compression``, ``FirstImageNo``,
                                        ``ImageCount``, ``OffImageHeader``, ``OffSetup``,
                                        ``OffImageOffsets``
BITMAPINFOHEADER (40 B)   OffImageHeader ``biWidth``, ``biHeight``, ``biBitCount`` (storage: 8 or
                                        16 bit, or 10/12-bit packed), ``biSizeImage``,
                                        ``biClrImportant`` (white level of old files)
SETUP                     OffSetup      ``FrameRate16`` (0), ``Mark`` "ST" (140), ``Length``
                                        (142), ``CFA`` (808), ``FrameRate`` (768), ``RealBPP``
                                        (896), ``SoftwareVersion`` (800);
                                        offsets in bytes from OffSetup
image pointers            OffImageOffsets ``ImageCount`` x uint64
========================  ============  ==========================================================

Each image starts with an annotation block: ``AnnotationSize`` (uint32, the block's size
including this field and the trailing ``ImageSize`` uint32), then the pixels, rows bottom-up
(a positive ``biHeight`` in the bitmap convention). Legacy files (older Phantom software) have a
shorter SETUP: a field beyond its ``Length`` is absent, and then the 16-bit ``FrameRate16`` is the
frame rate and ``biClrImportant`` (a power of two) the white level. Newer files saturate
``FrameRate16`` at 65535 and state the frame rate in the 32-bit ``FrameRate``.

Between SETUP and the pointer array lie optional tagged blocks (uint32 size, uint16 type,
uint16 reserved, data); type 1002 holds one TIME64 per image (uint32 fraction of a second in
the low word, uint32 seconds in the high word). A file saved with decimation (every k-th
recorded frame) keeps the recording rate in ``FrameRate``: the time stamps give ``k``, and the
frames' own rate is ``FrameRate / k``.

Packed 10/12-bit pixels are unpacked big-endian (most significant bits first) and their rows
flipped like the others; neither sample file is packed, so that layout is tested on synthetic
bytes only. Only monochrome, uncompressed files are read (colour or compressed ones raise an
:class:`~cavilib.errors.InputError` saying so). Reading is a read-only ``numpy.memmap``: opening a
long video costs its header only, a frame costs its own bytes.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = ["read_cine_header", "read_cine_frame", "read_cine_frames", "read_cine_times",
           "unpack_10bit", "unpack_12bit"]

_FILE_HEADER = np.dtype([("type", "S2"), ("header_size", "<u2"), ("compression", "<u2"),
                         ("version", "<u2"), ("first_movie_image", "<i4"),
                         ("total_image_count", "<u4"), ("first_image_no", "<i4"),
                         ("image_count", "<u4"), ("off_image_header", "<u4"),
                         ("off_setup", "<u4"), ("off_image_offsets", "<u4"),
                         ("trigger_time", "<u8")])
_BITMAP_HEADER = np.dtype([("size", "<u4"), ("width", "<i4"), ("height", "<i4"),
                           ("planes", "<u2"), ("bit_count", "<u2"), ("compression", "<u4"),
                           ("size_image", "<u4"), ("x_pels_per_meter", "<i4"),
                           ("y_pels_per_meter", "<i4"), ("clr_used", "<u4"),
                           ("clr_important", "<u4")])
# byte offsets inside SETUP (its fields are packed, no alignment padding)
_SETUP = {"frame_rate_16": (0, "<u2"), "mark": (140, "S2"), "length": (142, "<u2"),
          "frame_rate": (768, "<u4"), "software_version": (800, "<u4"), "cfa": (808, "<u4"),
          "real_bpp": (896, "<u4")}


def _field(buf: np.ndarray, offset: int, dtype: str, path, what: str):
    dt = np.dtype(dtype)
    if offset + dt.itemsize > buf.size:
        raise InputError(f"{path}: truncated .cine file (ends inside the {what}); re-export it")
    return buf[offset:offset + dt.itemsize].view(dt)[0]


def _struct(buf: np.ndarray, offset: int, dtype: np.dtype, path, what: str):
    if offset + dtype.itemsize > buf.size:
        raise InputError(f"{path}: truncated .cine file (ends inside the {what}); re-export it")
    return buf[offset:offset + dtype.itemsize].view(dtype)[0]


def _open(path) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: .cine file not found")
    if path.stat().st_size < _FILE_HEADER.itemsize:
        raise InputError(f"{path}: too short to be a .cine file ({path.stat().st_size} bytes)")
    return np.memmap(path, dtype=np.uint8, mode="r")


def read_cine_header(path: str | os.PathLike) -> dict:
    """Read and check the headers of a Phantom ``.cine`` file.

    Parameters
    ----------
    path : path-like
        The ``.cine`` file.

    Returns
    -------
    dict
        ``path``; ``n_frames`` (the images the file holds); ``first_image_no`` (the first image's
        number relative to the trigger); ``width``, ``height`` [px]; ``frame_rate`` [1/s] of the frames in the file;
        ``frame_rate_recorded`` [1/s] (the camera's, SETUP ``FrameRate``) and ``decimation``
        (recorded frames per saved frame, from the time stamps; 1 without them); ``times_s``
        (float array [s] from the first image, or None);
        ``storage_bits`` (bits per pixel in the file: 8, 16, or 10/12 packed); ``bit_depth``
        (the sensor's real bits per pixel, e.g. 12); ``white_level`` (largest valid count,
        ``2**bit_depth - 1``); ``dtype`` of the decoded frames (uint8 or uint16);
        ``software_version`` (of the Phantom software that wrote the file), ``setup_length``
        [bytes] (shorter in legacy files);
        ``image_offsets`` (int64 array, byte offset of each image's pixels) and
        ``image_size`` [bytes].

    Raises
    ------
    InputError
        Naming the file: not a .cine file, truncated, colour or compressed, an image count that
        the pointer array or the file size contradicts, or an unsupported bit depth.
    """
    buf = _open(path)
    size = buf.size
    fh = _struct(buf, 0, _FILE_HEADER, path, "file header")
    if fh["type"] != b"CI":
        raise InputError(f"{path}: not a Phantom .cine file (starts with {bytes(fh['type'])!r}, "
                         "expected b'CI')")
    if int(fh["compression"]) != 0:
        raise InputError(f"{path}: .cine compression {int(fh['compression'])} (colour or "
                         "un-interpolated); only monochrome uncompressed files are read; export "
                         "the video as grey TIFF")
    bi = _struct(buf, int(fh["off_image_header"]), _BITMAP_HEADER, path, "bitmap header")
    width, height = int(bi["width"]), abs(int(bi["height"]))
    if width <= 0 or height <= 0:
        raise InputError(f"{path}: image size {width} x {height} in the bitmap header is invalid")
    off_setup = int(fh["off_setup"])
    if _field(buf, off_setup + 140, "S2", path, "setup") != b"ST":
        raise InputError(f"{path}: the SETUP block has no 'ST' mark; the file is damaged")
    setup_len = int(_field(buf, off_setup + 142, "<u2", path, "setup"))

    def setup(name):
        off, dt = _SETUP[name]
        if off + np.dtype(dt).itemsize > setup_len:
            return None  # the field is newer than the file's SETUP
        return _field(buf, off_setup + off, dt, path, "setup").item()

    cfa = setup("cfa") or 0
    if cfa != 0:
        raise InputError(f"{path}: a colour .cine (CFA {cfa}); only monochrome files are read")
    rate32, rate16 = setup("frame_rate"), setup("frame_rate_16")
    recorded = float(rate32) if rate32 else float(rate16 or 0)
    if recorded <= 0:
        raise InputError(f"{path}: the SETUP states no frame rate; set `bubbles.fps` in the params")

    n = int(fh["image_count"])
    if n <= 0:
        raise InputError(f"{path}: the file header says it holds no images")
    off_ptr = int(fh["off_image_offsets"])
    if off_ptr + 8 * n > size:
        raise InputError(f"{path}: the header announces {n} images but the file ends inside "
                         "their pointer array; the file is truncated")
    starts = buf[off_ptr:off_ptr + 8 * n].view("<u8").astype(np.int64)
    if np.any(starts + 8 > size) or np.any(starts < off_ptr + 8 * n):
        bad = int(np.argmax((starts + 8 > size) | (starts < off_ptr + 8 * n)))
        raise InputError(f"{path}: the header announces {n} images but image {bad} starts outside "
                         f"the file (offset {int(starts[bad])}, file {size} bytes); the file is "
                         "truncated (re-export it)")
    # each image's annotation size and image size, gathered for all images at once
    ann = buf[starts[:, None] + np.arange(4)].copy().view("<u4")[:, 0].astype(np.int64)
    if np.any(ann < 8) or np.any(starts + ann > size):
        raise InputError(f"{path}: an image's annotation block is invalid; the file is damaged")
    img_size = buf[(starts + ann - 4)[:, None] + np.arange(4)].copy().view("<u4")[:, 0]
    img_size = img_size.astype(np.int64)
    if np.any(img_size != img_size[0]):
        raise InputError(f"{path}: images of different sizes ({sorted(set(img_size.tolist()))} "
                         "bytes); the file is damaged")
    image_size = int(img_size[0])
    if np.any(starts + ann + image_size > size):
        last = int(np.argmax(starts + ann + image_size > size))
        raise InputError(f"{path}: the header announces {n} images but the file holds only "
                         f"{last}; the file is truncated (re-export it)")
    storage_bits, rem = divmod(8 * image_size, width * height)
    if rem or storage_bits not in (8, 10, 12, 16):
        raise InputError(f"{path}: {image_size} bytes per {width} x {height} image is not 8, 16 "
                         "or 10/12-bit packed pixels; unsupported .cine layout")
    times = _tagged_times(buf, off_setup + setup_len, off_ptr, n)
    decimation, frame_rate = 1, recorded
    if times is not None and n > 1:
        times = times - times[0]
        dt = np.median(np.diff(times))
        if dt > 0:
            k = max(1, int(round(recorded * dt)))
            # the saved frames' rate: the recording rate / an integer decimation when the time
            # stamps agree with it to 1 %, else the stamps' own median rate
            decimation = k
            frame_rate = recorded / k if abs(recorded * dt / k - 1) < 0.01 else 1.0 / dt
    real = setup("real_bpp")
    if real:
        bit_depth = int(real)
    elif storage_bits in (10, 12):
        bit_depth = storage_bits
    elif int(bi["clr_important"]) > 1:  # legacy files: the white level as a power of two
        bit_depth = int(np.ceil(np.log2(int(bi["clr_important"]))))
    else:
        bit_depth = storage_bits
    if bit_depth > storage_bits or bit_depth < 1:
        raise InputError(f"{path}: a real bit depth of {bit_depth} does not fit {storage_bits}-bit "
                         "pixels; the header is inconsistent")
    return {"path": str(path), "n_frames": n, "first_image_no": int(fh["first_image_no"]),
            "width": width, "height": height, "bottom_up": int(bi["height"]) > 0,
            "frame_rate": frame_rate, "frame_rate_recorded": recorded, "decimation": decimation,
            "times_s": times, "storage_bits": storage_bits, "bit_depth": bit_depth,
            "white_level": 2 ** bit_depth - 1,
            "dtype": np.dtype(np.uint8 if storage_bits == 8 else np.uint16),
            "software_version": setup("software_version"), "setup_length": setup_len,
            "image_offsets": starts + ann, "image_size": image_size}


def _tagged_times(buf: np.ndarray, start: int, stop: int, n: int) -> np.ndarray | None:
    """Seconds of each image from the tagged block 1002 between ``start`` and ``stop``, or None."""
    off = start
    while off + 8 <= stop:
        size = int(buf[off:off + 4].view("<u4")[0])
        kind = int(buf[off + 4:off + 6].view("<u2")[0])
        if size < 8 or kind == 1004:  # 1004 (range data) ends the parsable blocks
            return None
        if kind == 1002 and size - 8 >= 8 * n and off + 8 + 8 * n <= stop:
            t = buf[off + 8:off + 8 + 8 * n].view("<u8")
            return (t >> np.uint64(32)).astype(np.float64) + (t & np.uint64(0xFFFFFFFF)) / 2.0 ** 32
        off += size
    return None


def read_cine_times(path: str | os.PathLike) -> np.ndarray | None:
    """Time stamps of the images [s] (from the file's tagged block 1002, first image = 0), or
    None when the file has none."""
    return read_cine_header(path)["times_s"]


def unpack_10bit(raw: np.ndarray) -> np.ndarray:
    """Unpack big-endian 10-bit packed pixels (5 bytes -> 4 pixels) to uint16 [counts]."""
    b = np.asarray(raw, dtype=np.uint8).reshape(-1, 5).astype(np.uint16)
    out = np.empty((b.shape[0], 4), np.uint16)
    out[:, 0] = (b[:, 0] << 2) | (b[:, 1] >> 6)
    out[:, 1] = ((b[:, 1] & 0x3F) << 4) | (b[:, 2] >> 4)
    out[:, 2] = ((b[:, 2] & 0x0F) << 6) | (b[:, 3] >> 2)
    out[:, 3] = ((b[:, 3] & 0x03) << 8) | b[:, 4]
    return out.reshape(-1)


def unpack_12bit(raw: np.ndarray) -> np.ndarray:
    """Unpack big-endian 12-bit packed pixels (3 bytes -> 2 pixels) to uint16 [counts]."""
    b = np.asarray(raw, dtype=np.uint8).reshape(-1, 3).astype(np.uint16)
    out = np.empty((b.shape[0], 2), np.uint16)
    out[:, 0] = (b[:, 0] << 4) | (b[:, 1] >> 4)
    out[:, 1] = ((b[:, 1] & 0x0F) << 8) | b[:, 2]
    return out.reshape(-1)


def read_cine_frame(header: dict, i: int, *, buf: np.ndarray | None = None) -> np.ndarray:
    """Frame ``i`` (0 = the file's first image) of a ``.cine`` file, top row first.

    Parameters
    ----------
    header : dict
        From :func:`read_cine_header`.
    i : int
        Frame index in ``[0, n_frames)``.
    buf : numpy.memmap, optional
        The file mapped as uint8 (re-used by a frame source; mapped here if omitted).

    Returns
    -------
    (height, width) uint8 or uint16 array [counts], a copy (the file is never written).
    """
    n = header["n_frames"]
    if not 0 <= i < n:
        raise IndexError(f"{header['path']}: frame {i} outside 0..{n - 1}")
    buf = _open(header["path"]) if buf is None else buf
    a = int(header["image_offsets"][i])
    raw = buf[a:a + header["image_size"]]
    bits = header["storage_bits"]
    if bits == 8:
        px = np.array(raw)
    elif bits == 16:
        px = raw.view("<u2").astype(np.uint16)
    elif bits == 10:
        px = unpack_10bit(raw)
    else:
        px = unpack_12bit(raw)
    img = px.reshape(header["height"], header["width"])
    return np.ascontiguousarray(img[::-1]) if header["bottom_up"] else img


def read_cine_frames(path: str | os.PathLike, indices=None) -> np.ndarray:
    """Frames of a ``.cine`` file as a (n, height, width) stack [counts].

    Parameters
    ----------
    path : path-like
    indices : sequence of int, optional
        Frames to read (default all).
    """
    header = read_cine_header(path)
    buf = _open(path)
    idx = range(header["n_frames"]) if indices is None else indices
    return np.stack([read_cine_frame(header, int(i), buf=buf) for i in idx])
