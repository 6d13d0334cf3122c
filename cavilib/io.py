"""Frame sources and result files: atomic writes with provenance.

Results are written to a temporary name in the destination folder and renamed into place
(``os.replace`` is atomic on POSIX), so an interrupted run never leaves a half-written file that
the next notebook would trust. Every JSON result carries a ``provenance`` block: the params file
and its hash, the seed, the git commit, package versions and the checksums of the inputs.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import glob as _glob
import hashlib
import io as _io
import json
import os
import subprocess
import tempfile
from pathlib import Path
from typing import Iterable, Iterator

import cv2
import numpy as np

from .errors import InputError, OutputError

__all__ = ["atomic_path", "output_error", "shareable", "fsync_path", "write_json", "read_json", "write_npz", "read_npz", "write_table",
           "read_table", "write_png", "save_figure", "provenance", "file_sha256", "read_image",
           "list_frames", "FrameSource", "frame_chunks", "open_frames", "write_frames",
           "package_versions", "git_commit", "read_provenance", "frame_key", "pair_stereo_files",
           "orient", "OrientedFrames"]


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def shareable(path: str | os.PathLike) -> None:
    """Give a file the permissions a plain ``open`` would: 0o666 minus the umask (0644 by
    default); ``tempfile.mkstemp`` creates 0600 files colleagues cannot read."""
    os.chmod(path, 0o666 & ~_umask())


def fsync_path(path: str | os.PathLike) -> None:
    """Flush a file's bytes to the disk (before renaming it into place)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


_FIXES = {
    errno.ENOSPC: "the disk is full: free some space (or pass --out a folder on another disk) and rerun",
    errno.EDQUOT: "the disk quota is exhausted: free some space (or pass --out another folder) and rerun",
    errno.EROFS: "the file system is read-only: pass --out a writable folder",
    errno.EACCES: "no permission to write there: pass --out a folder you may write to",
    errno.EPERM: "no permission to write there: pass --out a folder you may write to",
    errno.ENOTDIR: "a regular file is in the way of the folder: move it, or pass --out another folder",
    errno.EEXIST: "a regular file is in the way of the folder: move it, or pass --out another folder",
}


def output_error(path: str | os.PathLike, exc: OSError) -> OutputError:
    """An :class:`OutputError` naming ``path``, the system's reason and the fix."""
    reason = exc.strerror or str(exc)
    fix = _FIXES.get(exc.errno, "check that the folder exists and is writable, or pass --out another folder")
    where = f" ({exc.filename})" if exc.filename and str(exc.filename) != str(path) else ""
    return OutputError(f"{path}: cannot write: {reason}{where}; {fix}")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success fsync it, give it the umask's
    permissions and rename it onto ``path``.

    Raises
    ------
    OutputError
        The folder cannot be created or written (read-only, under a regular file, disk full).
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", suffix=".tmp" + path.suffix,
                                   dir=path.parent)
        os.close(fd)
    except OutputError:
        raise
    except OSError as exc:
        raise output_error(path, exc) from None
    try:
        try:
            yield Path(tmp)
            fsync_path(tmp)
            shareable(tmp)
            os.replace(tmp, path)
        except OutputError:
            raise
        except OSError as exc:
            if exc.errno in _FIXES:
                raise output_error(path, exc) from None
            raise
        _fsync_dir(path.parent)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
        raise


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating,)):
        obj = float(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, float) and not np.isfinite(obj):
        return None  # JSON has no NaN; None says "not available" explicitly
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_json(path, data: dict, *, provenance: dict | None = None) -> Path:
    """Write ``data`` (plus a ``provenance`` block if given) as JSON, atomically."""
    payload = dict(data)
    if provenance is not None:
        payload["provenance"] = provenance
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(_jsonable(payload), indent=2, sort_keys=False) + "\n")
    return Path(path)


def read_json(path, *, what: str = "result", produced_by: str | None = None) -> dict:
    """Read a JSON result; a missing file is an InputError saying which notebook writes it."""
    path = Path(path)
    if not path.is_file():
        hint = f"; run {produced_by} first" if produced_by else ""
        raise InputError(f"{path}: {what} not found{hint}")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc}); delete it and re-run the notebook that writes it") from None


def write_npz(path, *, provenance: dict | None = None, **arrays) -> Path:
    """Write arrays to a compressed .npz atomically, with provenance as a JSON string."""
    if provenance is not None:
        arrays["provenance"] = np.array(json.dumps(_jsonable(provenance)))
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
    return Path(path)


def read_npz(path, *, required: Iterable[str] = (), produced_by: str | None = None) -> dict:
    """Read an .npz into a dict, checking that ``required`` keys are present."""
    path = Path(path)
    if not path.is_file():
        hint = f"; run {produced_by} first" if produced_by else ""
        raise InputError(f"{path}: file not found{hint}")
    try:
        with np.load(path, allow_pickle=False) as z:
            out = {k: z[k] for k in z.files}
    except Exception as exc:  # zipfile / value errors for a corrupt file
        raise InputError(f"{path}: cannot read ({exc}); re-create it") from None
    missing = [k for k in required if k not in out]
    if missing:
        raise InputError(f"{path}: missing key(s) {missing}; it was not written by cavilib or is from an older version")
    return out


def _sidecar(path: Path) -> Path:
    return path.with_suffix(".provenance.json")


def write_table(path, df, *, provenance: dict | None = None) -> Path:
    """Write a tidy DataFrame as Parquet (or CSV by suffix) atomically.

    Provenance goes into the Parquet metadata. A CSV gets a sidecar ``<name>.provenance.json``
    with its row count and sha256 (and the provenance), written before the CSV is renamed into
    place, so :func:`read_table` can tell a truncated or half-replaced CSV.
    """
    path = Path(path)
    with atomic_path(path) as tmp:
        if path.suffix == ".csv":
            df.to_csv(tmp, index=False)
            table = {"rows": int(len(df)), "columns": [str(c) for c in df.columns],
                     "sha256": file_sha256(tmp)}
            write_json(_sidecar(path), {"table": table}, provenance=provenance)
        else:
            import pyarrow as pa
            import pyarrow.parquet as pq
            table = pa.Table.from_pandas(df, preserve_index=False)
            if provenance is not None:
                meta = dict(table.schema.metadata or {})
                meta[b"cavilib.provenance"] = json.dumps(_jsonable(provenance)).encode()
                table = table.replace_schema_metadata(meta)
            pq.write_table(table, tmp)
    return path


def _check_csv(path: Path) -> int | None:
    """Rows a CSV should have (from cavilib's sidecar), after checking the bytes; None for a
    foreign CSV, whose last line is checked for truncation instead."""
    import csv
    if path.stat().st_size == 0:
        raise InputError(f"{path}: the CSV file is empty; re-create it (or re-run the notebook "
                         "that writes it)")
    side = _sidecar(path)
    if side.is_file():
        try:
            meta = json.loads(side.read_text()).get("table")
        except (json.JSONDecodeError, AttributeError, UnicodeDecodeError):
            meta = None
        if isinstance(meta, dict) and "sha256" in meta:
            if file_sha256(path) != meta["sha256"]:
                raise InputError(f"{path}: does not match its sidecar {side.name} (written with "
                                 f"{meta.get('rows')} rows): truncated or changed after cavilib "
                                 "wrote it; re-run the notebook that writes it (or delete the "
                                 "sidecar if you edited the CSV on purpose)")
            return int(meta["rows"])
    with open(path, "rb") as fh:
        head = fh.readline()
        fh.seek(0, os.SEEK_END)
        size = fh.tell()
        fh.seek(max(0, size - 65536))
        tail = fh.read()
    if tail.endswith(b"\n"):
        return None  # ends at a line boundary: pandas reads whole lines only
    lines = tail.splitlines()
    try:
        n_head = len(next(csv.reader([head.decode("utf-8", "replace")])))
        n_last = len(next(csv.reader([lines[-1].decode("utf-8", "replace")])))
    except (csv.Error, StopIteration):
        return None
    if len(lines) > 1 and n_last != n_head:
        raise InputError(f"{path}: the last line has {n_last} field(s) where the header has "
                         f"{n_head}: the file looks truncated; re-create or re-export it")
    return None


def read_table(path, *, produced_by: str | None = None):
    """Read a Parquet or CSV table written by :func:`write_table` (or a foreign one).

    Raises
    ------
    InputError
        Missing, empty, truncated (a cavilib CSV that does not match its sidecar's row count and
        checksum, a foreign CSV with a ragged last line, a truncated Parquet file) or unreadable.
    """
    import pandas as pd
    path = Path(path)
    if not path.is_file():
        hint = f"; run {produced_by} first" if produced_by else ""
        raise InputError(f"{path}: table not found{hint}")
    hint = f"re-run {produced_by}" if produced_by else "re-create it"
    if path.suffix == ".csv":
        rows = _check_csv(path)
        try:
            df = pd.read_csv(path)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
            msg = " ".join(str(exc).split())
            raise InputError(f"{path}: cannot read as CSV ({msg}); {hint}") from None
        if rows is not None and len(df) != rows:
            raise InputError(f"{path}: {len(df)} rows where its sidecar says {rows}; {hint}")
        return df
    try:
        return pd.read_parquet(path)
    except Exception as exc:  # noqa: BLE001 - pyarrow raises ArrowInvalid, OSError, ...
        msg = " ".join(str(exc).split())
        raise InputError(f"{path}: cannot read as Parquet ({type(exc).__name__}: {msg}): "
                         f"truncated or not a Parquet file; {hint}") from None


def write_png(path, image: np.ndarray) -> Path:
    """Write an image as PNG atomically."""
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise InputError(f"{path}: could not encode the image as PNG")
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.tobytes())
    return Path(path)


def save_figure(fig, path_stem, *, formats=("png",), dpi: int = 110) -> list[Path]:
    """Save a matplotlib figure as ``<stem>.<fmt>`` for each format, atomically."""
    out = []
    for fmt in formats:
        path = Path(f"{path_stem}.{fmt}")
        buf = _io.BytesIO()
        # a fixed date keeps PDF/SVG files byte-identical between runs
        meta = {"Software": "cavilib"} if fmt == "png" else {"Creator": "cavilib"}
        if fmt in ("pdf",):
            meta["CreationDate"] = None
        if fmt == "svg":
            meta = {"Creator": "cavilib", "Date": None}
        fig.savefig(buf, format=fmt, dpi=dpi, bbox_inches="tight", metadata=meta)
        with atomic_path(path) as tmp:
            tmp.write_bytes(buf.getvalue())
        out.append(path)
    return out


def file_sha256(path, *, chunk: int = 1 << 20) -> str:
    """sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def git_commit(cwd=None) -> str | None:
    """The git commit of the cavilib checkout (with ``-dirty`` for local changes), or None."""
    cwd = cwd or Path(__file__).resolve().parent.parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True,
                             text=True, timeout=5)
        if rev.returncode != 0:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=cwd,
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return rev.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


def package_versions() -> dict:
    """Versions of cavilib and the packages its numbers depend on."""
    import importlib.metadata as md
    out = {}
    for name in ("cavilib", "numpy", "scipy", "pandas", "opencv-contrib-python-headless",
                 "onnxruntime", "matplotlib"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    from . import __version__
    out["cavilib"] = out["cavilib"] or __version__
    out["cv2"] = cv2.__version__
    return out


def _written_utc() -> str:
    """Now, or ``SOURCE_DATE_EPOCH`` (the reproducible-builds convention) when it is set, so that
    two runs of the same params give byte-identical results and summaries."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH", "").strip()
    if epoch:
        try:
            t = _dt.datetime.fromtimestamp(int(epoch), _dt.timezone.utc)
        except (ValueError, OverflowError, OSError):
            raise InputError(f"SOURCE_DATE_EPOCH={epoch!r}: not a Unix time in seconds; unset it "
                             "or give an integer, e.g. SOURCE_DATE_EPOCH=$(date +%s)") from None
    else:
        t = _dt.datetime.now(_dt.timezone.utc)
    return t.replace(microsecond=0).isoformat()


def provenance(params=None, *, inputs: Iterable = (), stage: str | None = None,
               extra: dict | None = None) -> dict:
    """The provenance block written with every result.

    Parameters
    ----------
    params : cavilib.params.Params, optional
    inputs : iterable of paths
        Input files whose sha256 is recorded (large files: size and mtime are recorded instead of
        hashing more than 64 MiB).
    stage : str
        The notebook or function that wrote the result.
    """
    files = {}
    for p in inputs:
        p = Path(p)
        if not p.is_file():
            continue
        if p.stat().st_size > 64 * 2 ** 20:
            files[str(p)] = {"size": p.stat().st_size, "mtime": p.stat().st_mtime}
        else:
            files[str(p)] = file_sha256(p)
    block = {
        "stage": stage,
        "params_file": None if params is None else params.path,
        "params_sha256": None if params is None else params.sha256,
        "condition": None if params is None else params.condition.name,
        "seed": None if params is None else params.seed,
        "source": None if params is None else params.source,
        "git_commit": git_commit(),
        "versions": package_versions(),
        "inputs": files,
        "written_utc": _written_utc(),
    }
    if extra:
        block.update(extra)
    return block


def read_provenance(path) -> dict | None:
    """The provenance block of a result written by cavilib (JSON, .npz, Parquet or a CSV's
    sidecar), or None when the file has none (or cannot be read: the reader reports that)."""
    path = Path(path)
    try:
        if path.suffix == ".json":
            prov = json.loads(path.read_text()).get("provenance")
        elif path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                prov = json.loads(str(z["provenance"])) if "provenance" in z.files else None
        elif path.suffix in (".parquet", ".pq"):
            import pyarrow.parquet as pq
            meta = pq.read_schema(path).metadata or {}
            raw = meta.get(b"cavilib.provenance")
            prov = json.loads(raw) if raw else None
        elif path.suffix == ".csv":
            side = _sidecar(path)
            prov = json.loads(side.read_text()).get("provenance") if side.is_file() else None
        else:
            prov = None
    except Exception:  # noqa: BLE001 - unreadable provenance: the file's own reader says why
        return None
    return prov if isinstance(prov, dict) else None


# --------------------------------------------------------------------------------------------
# Frames
# --------------------------------------------------------------------------------------------

IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg", ".pgm")
VIDEO_SUFFIXES = (".avi", ".mp4", ".mov", ".mkv", ".cine")


def read_image(path, *, grey: bool = True) -> np.ndarray:
    """Read an image file (8 or 16 bit); a missing or corrupt file is an InputError naming it."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: image file not found")
    flag = cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_UNCHANGED
    if path.suffix.lower() in (".tif", ".tiff"):
        flag = cv2.IMREAD_ANYDEPTH | (0 if grey else cv2.IMREAD_ANYCOLOR)
    img = cv2.imread(str(path), flag)
    if img is None:
        raise InputError(f"{path}: cannot decode the image (corrupt or not an image); replace or remove it")
    if grey and img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return img


def list_frames(pattern: str, *, what: str = "frames") -> list[Path]:
    """Sorted image files matching a glob (a folder means every image in it).

    Folders and files that are not images (``notes.txt``) among the matches are left out, so
    the count is the number of images. No image is an InputError naming the pattern and what
    it matched instead.
    """
    pattern = str(pattern)
    if Path(pattern).is_dir():
        pattern = str(Path(pattern) / "*")
    hits = sorted(Path(p) for p in _glob.glob(pattern))
    if not hits:
        raise InputError(f"{pattern}: no {what} match this path or glob")
    files = [p for p in hits if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
    if not files:
        n_dir = sum(p.is_dir() for p in hits)
        others = [p.name for p in hits if not p.is_dir()]
        got = ", ".join(x for x in (f"{n_dir} folder(s)" if n_dir else "",
                                    f"{len(others)} other file(s) such as {others[0]}" if others else "")
                        if x)
        raise InputError(f"{pattern}: no image files ({', '.join(s.lstrip('.') for s in IMAGE_SUFFIXES)}) "
                         f"as {what}: it matches only {got}; give a glob of the images, "
                         "e.g. 'calib/cam1/*.png'")
    return files


def frame_key(path) -> int | None:
    """The frame number in a file name: the last run of digits of its stem (``left07`` -> 7,
    ``img12`` -> 12, ``C001H001S0001000003`` -> 1000003); None when the stem has no digit."""
    import re
    runs = re.findall(r"\d+", Path(path).stem)
    return int(runs[-1]) if runs else None


def pair_stereo_files(files1, files2, *, names=("cam1", "cam2")) -> dict:
    """Pair the images of two cameras by the frame number in their names.

    When every file of each camera has a distinct frame number (:func:`frame_key`) and the two
    cameras share at least one, the images are paired by that number: ``000.jpg`` goes with
    ``img0.jpg`` and ``left07.jpg`` with ``right07.jpg``, whatever the prefixes, the zero padding
    or the sort order of the names. Files whose number the other camera lacks are returned as
    unpaired. Otherwise (no numbers, repeated numbers, or no common number) the k-th file of each
    camera in sorted order are paired, which needs as many files in both.

    Parameters
    ----------
    files1, files2 : list of path
        The images of camera 1 and camera 2.
    names : (str, str)
        Camera labels for the messages.

    Returns
    -------
    dict
        ``files1``, ``files2``: the paired files (same length, pair order); ``keys``: the frame
        number of each pair (or its sorted index); ``by``: ``"frame number"`` or
        ``"sorted name"``; ``unpaired``: {name: [files without a partner]}.

    Raises
    ------
    InputError
        Pairing by sorted name with different numbers of files, or no pair at all.
    """
    f1 = sorted(Path(p) for p in files1)
    f2 = sorted(Path(p) for p in files2)
    k1 = [frame_key(p) for p in f1]
    k2 = [frame_key(p) for p in f2]
    usable = (None not in k1 and None not in k2 and len(set(k1)) == len(k1)
              and len(set(k2)) == len(k2) and set(k1) & set(k2))
    if usable:
        common = sorted(set(k1) & set(k2))
        m1, m2 = dict(zip(k1, f1)), dict(zip(k2, f2))
        out = {"files1": [m1[k] for k in common], "files2": [m2[k] for k in common],
               "keys": common, "by": "frame number",
               "unpaired": {names[0]: [str(m1[k]) for k in sorted(set(k1) - set(common))],
                            names[1]: [str(m2[k]) for k in sorted(set(k2) - set(common))]}}
    else:
        if len(f1) != len(f2):
            where = lambda f: str(f[0].parent) if f else "(none)"
            raise InputError(
                f"stereo images cannot be paired: the file names carry no distinct frame "
                f"numbers common to both cameras, and pairing by sorted name needs as many images "
                f"in each camera: {len(f1)} in {where(f1)} ({names[0]}) but {len(f2)} in "
                f"{where(f2)} ({names[1]}); name the images of a pair with the same number "
                "(e.g. left07.png / right07.png) or remove the unpaired ones")
        out = {"files1": f1, "files2": f2, "keys": list(range(len(f1))), "by": "sorted name",
               "unpaired": {names[0]: [], names[1]: []}}
    if not out["files1"]:
        raise InputError(f"no stereo pair: the frame numbers of {names[0]} and {names[1]} have "
                         "nothing in common")
    return out


class FrameSource:
    """Random-access frames from an image folder/glob, a multi-page TIFF stack or a video file.

    ``len(src)`` frames; ``src[i]`` a grey image; ``src.chunks(n)`` streams (start, stack) blocks
    so a long video never has to be in memory. Phantom ``.cine`` files are read by
    :mod:`cavilib.cine` (memory-mapped, uint8 or uint16 [counts]); their header is ``src.cine``
    and their frame rate ``src.fps`` [1/s] (None for other sources).
    """

    def __init__(self, spec: str | os.PathLike):
        spec = str(spec)
        self.spec = spec
        self._files = None
        self._stack = None
        self._video = None
        self.cine = None
        self.fps = None
        if any(ch in spec for ch in "*?[") or Path(spec).is_dir():
            pattern = str(Path(spec) / "*") if Path(spec).is_dir() else spec
            files = [p for p in list_frames(pattern) if p.suffix.lower() in IMAGE_SUFFIXES]
            if not files:
                raise InputError(f"{spec}: no image files (png, tif, bmp, jpg) found")
            self._files = files
            self._n = len(files)
        else:
            path = Path(spec)
            if not path.is_file():
                raise InputError(f"{spec}: frame source not found")
            suf = path.suffix.lower()
            if suf in (".tif", ".tiff"):
                ok, pages = cv2.imreadmulti(str(path), flags=cv2.IMREAD_ANYDEPTH)
                if not ok or not pages:
                    raise InputError(f"{spec}: cannot read the TIFF stack")
                self._stack = pages
                self._n = len(pages)
            elif suf == ".cine":
                from .cine import read_cine_header
                self.cine = read_cine_header(path)
                self.fps = self.cine["frame_rate"]
                self._video = "cine"
                self._n = self.cine["n_frames"]
            elif suf in VIDEO_SUFFIXES:
                cap = cv2.VideoCapture(str(path))
                if not cap.isOpened():
                    raise InputError(f"{spec}: cannot open the video")
                self._n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
                cap.release()
                self._video = "cv2"
            elif suf in IMAGE_SUFFIXES:
                self._files = [path]
                self._n = 1
            else:
                raise InputError(f"{spec}: unknown frame source; give an image glob, a TIFF stack or a video")
        if self._n == 0:
            raise InputError(f"{spec}: the frame source is empty")

    def __len__(self) -> int:
        return self._n

    def __getstate__(self):
        # a process executor pickles the source: never the mapped file, which is re-opened
        state = dict(self.__dict__)
        state.pop("_cine_buf", None)
        return state

    def name(self, i: int) -> str:
        return str(self._files[i]) if self._files else f"{self.spec}[{i}]"

    def __getitem__(self, i: int) -> np.ndarray:
        if not -self._n <= i < self._n:
            raise IndexError(i)
        i %= self._n
        if self._files is not None:
            return read_image(self._files[i])
        if self._stack is not None:
            return self._stack[i]
        if self._video == "cv2":
            cap = cv2.VideoCapture(self.spec)
            cap.set(cv2.CAP_PROP_POS_FRAMES, i)
            ok, frame = cap.read()
            cap.release()
            if not ok:
                raise InputError(f"{self.spec}: cannot read frame {i} (corrupt video?)")
            return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
        from .cine import read_cine_frame
        if getattr(self, "_cine_buf", None) is None:
            self._cine_buf = np.memmap(self.spec, dtype=np.uint8, mode="r")
        return read_cine_frame(self.cine, i, buf=self._cine_buf)

    def chunks(self, size: int = 64, *, start: int = 0, stop: int | None = None):
        """Yield (first index, (n, rows, cols) stack) blocks of consecutive frames."""
        return frame_chunks(self, size, start=start, stop=stop)


def frame_chunks(source, size: int = 64, *, start: int = 0, stop: int | None = None):
    """Yield (first index, (n, rows, cols) stack) blocks of consecutive frames of any frame
    source (anything with ``len`` and integer indexing: user files or the twin's lazy videos)."""
    stop = len(source) if stop is None else min(stop, len(source))
    for a in range(start, stop, size):
        b = min(a + size, stop)
        yield a, np.stack([source[i] for i in range(a, b)])


def open_frames(spec) -> FrameSource:
    """Open a frame source (see :class:`FrameSource`)."""
    return spec if isinstance(spec, FrameSource) else FrameSource(spec)


def write_frames(folder, frames: Iterable[np.ndarray], *, start: int = 0, prefix: str = "") -> list[Path]:
    """Write frames as numbered PNG files ``<prefix>00000.png`` atomically."""
    folder = Path(folder)
    out = []
    for k, img in enumerate(frames, start=start):
        out.append(write_png(folder / f"{prefix}{k:05d}.png", img))
    return out


# ----------------------------------------------------------------------------- turned frames
def orient(image: np.ndarray, orientation: str) -> np.ndarray:
    """A frame turned so that the flow runs left to right (``bubbles.orientation``; a copy
    unless ``"none"``).

    ``rot180`` (flow right to left -> left to right), ``fliplr`` (mirror columns), ``flipud``
    (mirror rows), ``rot90cw`` / ``rot90ccw`` (a quarter turn clockwise / counter-clockwise as
    the image is displayed, row 0 on top), ``none``.

    Raises
    ------
    InputError
        An unknown ``orientation``.

    Examples
    --------
    >>> import numpy as np
    >>> orient(np.array([[1, 2], [3, 4]]), "rot90cw").tolist()
    [[3, 1], [4, 2]]
    """
    img = np.asarray(image)
    if orientation == "none":
        return img
    if orientation == "rot180":
        out = img[::-1, ::-1]
    elif orientation == "fliplr":
        out = img[:, ::-1]
    elif orientation == "flipud":
        out = img[::-1, :]
    elif orientation == "rot90cw":
        out = np.rot90(img, k=-1)
    elif orientation == "rot90ccw":
        out = np.rot90(img, k=1)
    else:
        raise InputError(f"`orientation` (`bubbles.orientation`): {orientation!r} is not one of "
                          "none, rot180, fliplr, flipud, rot90cw, rot90ccw")
    return np.ascontiguousarray(out)


class OrientedFrames:
    """A frame source whose frames are turned by :func:`orient` as they are read
    (``len``, ``[i]``, ``name(i)``, ``chunks``; picklable for the process executor)."""

    def __init__(self, source, orientation: str):
        self.source = source
        self.orientation = orientation

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, i: int) -> np.ndarray:
        return orient(self.source[i], self.orientation)

    def name(self, i: int) -> str:
        return self.source.name(i)

    def chunks(self, size: int = 64, *, start: int = 0, stop: int | None = None):
        return frame_chunks(self, size, start=start, stop=stop)
