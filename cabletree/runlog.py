"""Run logs: tick-level records written incrementally and atomically.

A log is a directory::

    LOGDIR/
      meta.json                 what ran (tree, cable, seed, command line, versions)
      ticks/000000.jsonl        tick records, one JSON object a line, one file per flush
      ticks/000001.jsonl        ...
      frames/moving-000042.png  tactile frames kept for replay (optional, decimated)
      summary.json              the run's result, written at the end

Every file is written to a temporary name and renamed into place, so a run killed at any
moment (even with SIGKILL) leaves only complete files: :func:`read_log` returns everything up
to the last flush. Records are plain dicts of numbers, strings, lists and bools.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cabletree.errors import ConfigError, Location

__all__ = ["LogContents", "RunLog", "atomic_write_bytes", "atomic_write_text", "check_writable",
           "read_log"]

_UMASK = os.umask(0)
os.umask(_UMASK)  # read once: the process's file-creation mask, for the files written here


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see either the old file or the whole new one
    (a temporary file in the same directory, renamed into place; the directory is created).

    Args:
        path: destination.
        data: content.

    Raises:
        OSError: the directory cannot be made or written, or ``path`` is a directory.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes 0600; a plain open() would not
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def check_writable(path: Path, what: str) -> Path:
    """Check, before any long work, that a file can be written at ``path`` later: it is not a
    directory, and its directory exists (it is created) and takes a new file.

    Args:
        path: the file to be written.
        what: what the file is, for the error (e.g. "data file").

    Returns:
        ``path``.

    Raises:
        ConfigError: naming the path and what is wrong.
    """
    if path.is_dir():
        raise ConfigError(f"is a directory, expected a {what} name", Location(str(path)))
    ancestor = path.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ConfigError(f"cannot write the {what} there: {ancestor} is not a directory",
                          Location(str(path)))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(prefix=f".{path.name}.", dir=path.parent):
            pass
    except OSError as exc:
        raise ConfigError(f"cannot write the {what} there: {exc.strerror}",
                          Location(str(path))) from None
    return path


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically, as :func:`atomic_write_bytes`.

    Args:
        path: destination.
        text: content.
    """
    atomic_write_bytes(path, text.encode("utf-8"))


def _plain(value: Any) -> Any:
    """JSON-able form of numpy values, dataclass-like records and non-finite floats."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return _plain(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if hasattr(value, "__dataclass_fields__"):
        return {k: _plain(getattr(value, k)) for k in value.__dataclass_fields__}
    return value


class RunLog:
    """Writes a run log directory.

    Args:
        directory: where to write (created; existing tick files are replaced).
        flush_every: tick records buffered before a chunk is written.
        meta: what ran, written at once to ``meta.json``.

    Use as a context manager, or call :meth:`close` (which flushes).
    """

    def __init__(self, directory: str | Path, flush_every: int = 125,
                 meta: Mapping[str, Any] | None = None):
        self.directory = Path(directory)
        try:
            (self.directory / "ticks").mkdir(parents=True, exist_ok=True)
            (self.directory / "frames").mkdir(exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"cannot create the log directory: {exc.strerror}",
                              str(directory)) from None
        for old in (self.directory / "ticks").glob("*.jsonl"):
            old.unlink()
        (self.directory / "summary.json").unlink(missing_ok=True)
        self.flush_every = max(1, int(flush_every))
        self._buffer: list[str] = []
        self._chunk = 0
        self.records = 0
        atomic_write_text(self.directory / "meta.json",
                          json.dumps(_plain(dict(meta or {})), indent=2))

    def tick(self, record: Mapping[str, Any]) -> None:
        """Append one tick record (flushed every ``flush_every`` records)."""
        self._buffer.append(json.dumps(_plain(dict(record)), separators=(",", ":")))
        self.records += 1
        if len(self._buffer) >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        """Write the buffered records as one complete chunk file."""
        if not self._buffer:
            return
        atomic_write_text(self.directory / "ticks" / f"{self._chunk:06d}.jsonl",
                          "\n".join(self._buffer) + "\n")
        self._chunk += 1
        self._buffer.clear()

    def frame(self, sensor: str, seq: int, image: np.ndarray) -> None:
        """Keep one tactile frame (RGB uint8) as a PNG for replay."""
        import cv2

        path = self.directory / "frames" / f"{sensor}-{seq:06d}.png"
        ok, data = cv2.imencode(".png", np.ascontiguousarray(image[:, :, ::-1]))
        if ok:
            fd, tmp = tempfile.mkstemp(prefix=".frame.", dir=path.parent)
            with os.fdopen(fd, "wb") as f:
                f.write(data.tobytes())
            os.replace(tmp, path)

    def summary(self, summary: Mapping[str, Any]) -> None:
        """Flush and write ``summary.json``."""
        self.flush()
        atomic_write_text(self.directory / "summary.json",
                          json.dumps(_plain(dict(summary)), indent=2))

    def close(self) -> None:
        """Flush what is buffered."""
        self.flush()

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class LogContents:
    """What :func:`read_log` found.

    Attributes:
        meta: the ``meta.json`` mapping.
        ticks: tick records in order.
        summary: the ``summary.json`` mapping, or None for a run that did not finish.
        frames: ``(sensor, seq, path)`` of the kept tactile frames, in order.
        directory: the log directory.
    """

    meta: dict[str, Any]
    ticks: list[dict[str, Any]]
    summary: dict[str, Any] | None
    frames: list[tuple[str, int, Path]] = field(default_factory=list)
    directory: Path | None = None

    @property
    def complete(self) -> bool:
        """Whether the run finished and wrote its summary."""
        return self.summary is not None

    def column(self, key: str) -> np.ndarray:
        """One numeric field over all ticks (NaN where absent); dotted keys reach into dicts."""
        out = np.full(len(self.ticks), np.nan)
        parts = key.split(".")
        for i, rec in enumerate(self.ticks):
            v: Any = rec
            for p in parts:
                v = v.get(p) if isinstance(v, dict) else None
            if isinstance(v, int | float) and not isinstance(v, bool):
                out[i] = v
            elif isinstance(v, bool):
                out[i] = float(v)
        return out


def _chunks(directory: Path) -> Iterator[Path]:
    yield from sorted((directory / "ticks").glob("[0-9]*.jsonl"))


def read_log(directory: str | Path) -> LogContents:
    """Read a run log, complete or cut short.

    Args:
        directory: the log directory.

    Returns:
        Its contents.

    Raises:
        ConfigError: not a run log.
    """
    d = Path(directory)
    meta_path = d / "meta.json"
    if not meta_path.is_file():
        raise ConfigError("not a cabletree run log (no meta.json)", str(directory))
    meta = json.loads(meta_path.read_text(encoding="utf-8"))
    ticks: list[dict[str, Any]] = []
    for chunk in _chunks(d):
        for line in chunk.read_text(encoding="utf-8").splitlines():
            if line:
                ticks.append(json.loads(line))
    summary_path = d / "summary.json"
    summary = json.loads(summary_path.read_text(encoding="utf-8")) if summary_path.is_file() \
        else None
    frames = []
    for f in sorted((d / "frames").glob("*.png")):
        sensor, _, seq = f.stem.rpartition("-")
        if seq.isdigit():
            frames.append((sensor, int(seq), f))
    return LogContents(meta, ticks, summary, frames, d)
