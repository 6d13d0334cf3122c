"""Phantom .cine files read by cavilib's own reader, checked against what the files state
independently of the reader: file-size arithmetic, the per-image time stamps, the bit depth."""
import struct
from pathlib import Path

import numpy as np
import pytest

from cavilib import params as params_mod
from cavilib.cine import read_cine_header, unpack_10bit, unpack_12bit
from cavilib.errors import InputError
from cavilib.io import open_frames

ROOT = Path(__file__).resolve().parent.parent
CINE = ROOT / ".." / "shared" / "data" / "cine"
# name -> (frames, rows, cols, the SETUP's real bits per pixel)
FILES = {"cine_781.cine": (15, 256, 256, 12), "cine_legacy.cine": (97, 128, 128, 14)}


def _stamp_rate(path):
    """Frame rate from the tagged block 1002 (one TIME64 per image), parsed with struct."""
    b = Path(path).read_bytes()
    off_setup, off_ptr = struct.unpack_from("<I", b, 28)[0], struct.unpack_from("<I", b, 32)[0]
    off = off_setup + struct.unpack_from("<H", b, off_setup + 142)[0]
    while off < off_ptr:
        size, kind = struct.unpack_from("<IH", b, off)
        if kind == 1002:
            n = (size - 8) // 8
            t = [(v >> 32) + (v & 0xFFFFFFFF) / 2 ** 32 for v in struct.unpack_from(f"<{n}Q", b, off + 8)]
            return (n - 1) / (t[-1] - t[0])
        off += size
    raise AssertionError("no time stamps")


def _smoothness(img):
    """Mean |difference of vertical neighbours| / grey-level spread: small for a camera image,
    ~1 for noise (e.g. bytes read at the wrong offset or in the wrong order)."""
    g = img.astype(float)
    return np.abs(np.diff(g, axis=0)).mean() / g.std()


@pytest.mark.parametrize("name", sorted(FILES))
def test_cine_frames_through_the_frame_source(name):
    path = CINE / name
    n, rows, cols, bits = FILES[name]
    src = open_frames(path)
    # frame count: the images fill the file after the first one, each annotation 8 B + pixels
    first = struct.unpack_from("<Q", path.read_bytes(), struct.unpack_from("<I", path.read_bytes(), 32)[0])[0]
    assert (path.stat().st_size - first) == n * (8 + rows * cols * 2)
    assert len(src) == n == src.cine["n_frames"]
    frames = np.stack([src[i] for i in range(len(src))])
    assert frames.shape == (n, rows, cols) and frames.dtype == np.uint16
    assert src.cine["bit_depth"] == bits and frames.max() <= 2 ** bits - 1
    # the frame rate of the saved frames matches the images' own time stamps
    assert src.fps == pytest.approx(_stamp_rate(path), rel=0.01)
    # pixels: not constant, inside the sensor's range, image-like, and consecutive frames alike
    assert frames.std() > 0.02 * 2 ** bits
    assert _smoothness(frames[0]) < 0.1
    # the same statistic rejects bytes read in the wrong order
    assert _smoothness(frames[0].byteswap()) > 3 * _smoothness(frames[0])
    assert np.corrcoef(frames[0].ravel(), frames[1].ravel())[0, 1] > 0.5
    # chunks give the same frames
    start, block = next(src.chunks(4))
    assert start == 0 and np.array_equal(block, frames[:4])


def test_decimated_file_states_recording_rate_and_saved_rate():
    h = read_cine_header(CINE / "cine_781.cine")
    # recorded at 90 000 fps, every 10th frame saved (the stamps are 111 us apart)
    assert h["frame_rate_recorded"] == 90000.0 and h["decimation"] == 10
    assert h["frame_rate"] == 9000.0
    legacy = read_cine_header(CINE / "cine_legacy.cine")
    assert legacy["decimation"] == 1 and legacy["setup_length"] < h["setup_length"]


def test_cine_frame_rate_fills_bubbles_fps_unless_set(tmp_path):
    video = (CINE / "cine_legacy.cine").resolve()
    f = tmp_path / "p.yaml"
    f.write_text(f"source: files\nbubbles: {{video: '{video}'}}\n")
    assert params_mod.load(f).bubbles.fps == pytest.approx(_stamp_rate(video), rel=0.01)
    f.write_text(f"source: files\nbubbles: {{video: '{video}', fps: 12000}}\n")
    assert params_mod.load(f).bubbles.fps == 12000.0


def _pack(values, bits):
    """Big-endian bit packing written from the definition (each value's bits, MSB first)."""
    v = np.asarray(values, dtype=">u2")
    allbits = np.unpackbits(v.view(np.uint8)).reshape(-1, 16)[:, 16 - bits:]
    return np.packbits(allbits.ravel())


@pytest.mark.parametrize("bits,unpack", [(10, unpack_10bit), (12, unpack_12bit)])
def test_packed_pixels_unpack_to_their_values(bits, unpack):
    rng = np.random.default_rng(3)
    values = rng.integers(0, 2 ** bits, size=4 * 60).astype(np.uint16)
    assert np.array_equal(unpack(_pack(values, bits)), values)


def test_truncated_and_foreign_files_name_the_problem(tmp_path):
    data = (CINE / "cine_781.cine").read_bytes()
    cut = tmp_path / "cut.cine"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"cut\.cine.*announces 15 images but image 8 starts outside"):
        open_frames(cut)
    cut.write_bytes(data[: len(data) - 100])  # the last image is cut short
    with pytest.raises(InputError, match=r"cut\.cine.*announces 15 images but the file holds only 14"):
        open_frames(cut)
    other = tmp_path / "other.cine"
    other.write_bytes(b"RIFF" + bytes(100))
    with pytest.raises(InputError, match="not a Phantom .cine file"):
        open_frames(other)


def test_cine_source_pickles_without_its_pixels():
    import pickle
    src = open_frames(CINE / "cine_legacy.cine")
    first = src[0]                       # maps the file
    blob = pickle.dumps(src)
    assert len(blob) < 20_000            # the header, not the 3 MB of frames
    again = pickle.loads(blob)
    assert np.array_equal(again[0], first) and again.fps == src.fps


def test_check_describes_a_cine_video(tmp_path, capsys):
    from cavilib import cli
    f = tmp_path / "p.yaml"
    f.write_text(f"source: files\nbubbles: {{video: '{(CINE / 'cine_781.cine').resolve()}'}}\n")
    assert cli.main(["check", str(f)]) == 0
    out = capsys.readouterr().out
    assert "Phantom .cine, 15 frames of 256 x 256 px, 12-bit, 9000 fps, every 10th of 90000 fps" in out
    assert "bubbles.fps = 9000" in out and "can run: 05" in out
