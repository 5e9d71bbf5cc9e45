"""Safe files: atomic writes, checksums, the output folder's manifest and the block checkpoints.

- Every file is written to a temporary file in the same folder, flushed, fsync'ed and renamed
  over the target (``os.replace``): a crash or a full disk leaves the previous file, never a
  truncated one.
- `OutputFolder` records in ``.nanosat_jax_manifest.json`` the SHA-256 of every file it wrote, so
  a later run overwrites only files nanosat_jax wrote and nobody changed since; anything else
  (a user's own ``samples.npz`` or figure) needs ``force``. ``summary.json`` is written last:
  it is the commit marker of a result.
- `CheckpointStore` keeps the blocks of one study with a stamp of everything that determines
  their numbers; each block carries the SHA-256 of its arrays and of the stamp, so a corrupt,
  mis-sized or foreign block is named in a warning and recomputed, and a folder holding another
  study's blocks is refused.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import re
import tempfile
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "atomic_write_bytes",
    "atomic_write_text",
    "npz_bytes",
    "sha256_bytes",
    "sha256_file",
    "OutputFolder",
    "CheckpointStore",
    "CheckpointWarning",
    "CheckpointMismatch",
    "fingerprint",
]


def _fsync_dir(directory: Path) -> None:
    # Makes the rename itself durable; not every platform lets a directory be opened.
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write_bytes(path: str | Path, data: bytes) -> str:
    """Write ``data`` to ``path`` atomically; returns its SHA-256 (hex)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would make results unreadable to the user's group
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)
    return sha256_bytes(data)


def atomic_write_text(path: str | Path, text: str) -> str:
    """Write UTF-8 ``text`` to ``path`` atomically; returns its SHA-256."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def npz_bytes(arrays: dict) -> bytes:
    """The bytes of ``np.savez(**arrays)`` (uncompressed), built in memory."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _check_directory(path: Path, what: str) -> None:
    """Create ``path`` if needed and prove it writable, before any computation."""
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{what} {path} exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as e:
        raise OSError(f"{what} {path} is not writable: {e.strerror or e}") from None


class OutputFolder:
    """A results folder that never overwrites files it did not write (without ``force``).

    ``names``: every file the run will write (relative to the folder). `OutputFolder` checks, before
    anything is computed, that the folder can be created and written, that it does not hold a
    committed result (``summary.json`` written by nanosat_jax) and that none of ``names`` is a file
    nanosat_jax did not write; ``force`` lifts the last two.
    """

    MANIFEST = ".nanosat_jax_manifest.json"
    COMMIT = "summary.json"

    def __init__(self, path: str | Path, names, force: bool = False, what: str = "output folder"):
        self.path, self.force = Path(path), force
        _check_directory(self.path, what)
        self._files = self._read_manifest()
        ours = lambda name: name in self._files and (self.path / name).is_file() and sha256_file(self.path / name) == self._files[name]
        if (self.path / self.COMMIT).exists() and not force:
            if ours(self.COMMIT):
                raise FileExistsError(f"{self.path} already holds results; pass --force (force=True) to overwrite them")
        for name in names:
            target = self.path / name
            if target.exists() and not force and not ours(name):
                raise FileExistsError(
                    f"{target} exists and was not written by nanosat_jax (or was changed since); "
                    "pass --force (force=True) to overwrite it, or choose another folder"
                )
        if force and (self.path / self.COMMIT).exists():
            # The old commit marker goes first: a run that fails from here on must not leave the
            # old summary next to new samples.
            (self.path / self.COMMIT).unlink()
            self._files.pop(self.COMMIT, None)
            self._write_manifest()

    def _read_manifest(self) -> dict:
        try:
            files = json.loads((self.path / self.MANIFEST).read_text())["files"]
            return {str(k): str(v) for k, v in files.items()}
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return {}

    def _write_manifest(self) -> None:
        atomic_write_text(self.path / self.MANIFEST, json.dumps({"files": self._files}, indent=1, sort_keys=True))

    def write_bytes(self, name: str, data: bytes) -> Path:
        target = self.path / name
        self._files[name] = atomic_write_bytes(target, data)
        self._write_manifest()
        return target

    def write_json(self, name: str, obj: Any) -> Path:
        return self.write_bytes(name, json.dumps(obj, indent=2).encode("utf-8"))

    def savez(self, name: str, arrays: dict) -> Path:
        return self.write_bytes(name, npz_bytes(arrays))

    def savefig(self, name: str, fig: Figure, dpi: int = 120) -> Path:
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=dpi)
        return self.write_bytes(name, buf.getvalue())


class CheckpointMismatch(ValueError):
    """A checkpoint folder holds blocks of another study (``path``: the folder)."""

    def __init__(self, message: str, path: Path):
        super().__init__(message)
        self.path = path


class CheckpointWarning(UserWarning):
    """A checkpoint block could not be used (corrupt, mis-sized, foreign) and is recomputed."""


_BLOCK_RE = re.compile(r"block_(\d{6,})_(\d+)\.npz")


def _digest(obj) -> str:
    return sha256_bytes(json.dumps(obj, sort_keys=True, default=str).encode("utf-8"))


def _arrays_digest(arrays: dict, stamp_digest: str, block: int, size: int) -> str:
    # The block's place in the stream is part of its checksum: a block copied to another index
    # (or size) of the same study does not pass.
    h = hashlib.sha256(f"{stamp_digest}|{block}|{size}|".encode())
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(f"{k}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


class CheckpointStore:
    """The block checkpoints of one study in ``directory``, tied to ``stamp`` (a JSON-able dict of
    everything that determines the numbers).

    A folder stamped by another study is refused (ValueError) while it holds blocks; with
    ``discard=True`` only the checkpoint files (``stamp.json``, ``block_*.npz``) are deleted, never
    anything else. A folder with a stamp but no blocks (a run that failed before its first block)
    is taken over.
    """

    STAMP = "stamp.json"

    def __init__(self, directory: str | Path, stamp: dict, discard: bool = False):
        self.path = Path(directory)
        _check_directory(self.path, "checkpoint folder")
        self.stamp = json.loads(json.dumps(stamp, sort_keys=True, default=str))
        self.digest = _digest(self.stamp)
        stamp_path = self.path / self.STAMP
        old = None
        if stamp_path.exists():
            try:
                old = json.loads(stamp_path.read_text())
            except (OSError, ValueError):
                old = {"unreadable": str(stamp_path)}
        blocks = self.block_files()
        if (old is not None and _digest(old) != self.digest) or (old is None and blocks):
            if discard:
                self.clear()
            elif blocks:
                differ = sorted(k for k in set(self.stamp) | set(old or {}) if (old or {}).get(k) != self.stamp.get(k))
                raise CheckpointMismatch(
                    f"checkpoint folder {self.path} holds {len(blocks)} block(s) of another study "
                    f"(differs in: {', '.join(differ) or 'stamp'}); use another checkpoint folder, "
                    "or discard them (CLI: --force)",
                    self.path,
                )
        if old is None or _digest(old) != self.digest:
            atomic_write_text(stamp_path, json.dumps(self.stamp, indent=1, sort_keys=True))

    def block_files(self) -> list[Path]:
        return sorted(p for p in self.path.iterdir() if _BLOCK_RE.fullmatch(p.name))

    def clear(self) -> None:
        """Delete this folder's checkpoint files (and leftover temporary files), nothing else."""
        for p in self.block_files():
            p.unlink()
        for p in self.path.glob(".block_*.tmp"):
            p.unlink()
        with contextlib.suppress(FileNotFoundError):
            (self.path / self.STAMP).unlink()

    def block_path(self, block: int, size: int) -> Path:
        return self.path / f"block_{block:06d}_{size}.npz"

    def load(self, block: int, size: int) -> dict[str, np.ndarray] | None:
        """The arrays of a valid block, or None (absent; or unusable: warns and names the file)."""
        path = self.block_path(block, size)
        if not path.exists():
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
            checksum, stamp = str(arrays.pop("__sha256__")), str(arrays.pop("__stamp__"))
            if stamp != self.digest:
                raise ValueError("it belongs to another study (stamp differs)")
            if checksum != _arrays_digest(arrays, stamp, block, size):
                raise ValueError("checksum mismatch")
            bad = [k for k, v in arrays.items() if v.ndim == 0 or v.shape[0] != size]
            if bad or not arrays:
                raise ValueError(f"wrong size: expected {size} samples, got shapes {[arrays[k].shape for k in bad]}")
        except Exception as e:  # any unreadable block is recomputed: zip, CRC, pickle, missing keys
            warnings.warn(f"checkpoint {path} is unusable ({type(e).__name__}: {e}); recomputing it", CheckpointWarning, stacklevel=3)
            return None
        return arrays

    def save(self, block: int, size: int, arrays: dict[str, np.ndarray]) -> None:
        meta = {"__sha256__": np.asarray(_arrays_digest(arrays, self.digest, block, size)), "__stamp__": np.asarray(self.digest)}
        atomic_write_bytes(self.block_path(block, size), npz_bytes({**arrays, **meta}))


def fingerprint(obj: object) -> Any:
    """A JSON-able description of ``obj`` that changes whenever its numbers could: for the
    checkpoint stamp. Arrays by dtype, shape and SHA-256 of their bytes; objects with
    ``describe()`` by it; other equinox modules by their leaves and static structure; functions
    by qualified name, a hash of their bytecode and constants, and their closure and defaults."""
    import equinox as eqx
    import jax

    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    if isinstance(obj, (np.ndarray, np.generic, jax.Array)):
        a = np.asarray(obj)
        if a.size <= 16:
            return {"dtype": a.dtype.str, "value": a.tolist()}
        return {"dtype": a.dtype.str, "shape": list(a.shape), "sha256": sha256_bytes(np.ascontiguousarray(a).tobytes())}
    if isinstance(obj, (tuple, list)):
        return [fingerprint(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): fingerprint(v) for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))}
    described = hasattr(obj, "describe") and callable(obj.describe) and not isinstance(obj, type)
    if isinstance(obj, eqx.Module):
        # The leaves and the static structure (every number), plus the readable record if any.
        leaves, treedef = jax.tree.flatten(obj)
        out = {"type": type(obj).__qualname__, "tree": str(treedef), "leaves": [fingerprint(v) for v in leaves]}
        return {**out, "describe": fingerprint(obj.describe())} if described else out
    if described:
        return {"type": type(obj).__qualname__, "describe": fingerprint(obj.describe())}
    code = getattr(obj, "__code__", None)
    if code is not None:
        consts = [c for c in code.co_consts if isinstance(c, (int, float, str, bytes, type(None)))]
        cells = [c.cell_contents for c in (obj.__closure__ or ())]
        return {
            "function": f"{getattr(obj, '__module__', '')}.{getattr(obj, '__qualname__', '')}",
            "code": sha256_bytes(code.co_code + repr(consts).encode() + repr(code.co_names).encode()),
            "closure": [fingerprint(c) if not callable(c) or hasattr(c, "__code__") else repr(c) for c in cells],
            "defaults": fingerprint(list(obj.__defaults__ or ())),
        }
    if callable(obj):
        return {"callable": f"{type(obj).__module__}.{type(obj).__qualname__}", "repr": repr(obj)}
    return repr(obj)
