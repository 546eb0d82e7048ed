"""Recording: rows go to a preallocated block, blocks go to the CSV as the run goes.

A run that stops early (an error, Ctrl-C) keeps every row up to its last
block; :meth:`Recorder.close` writes the partial block too.  The CSV header is
``time`` followed by ``component.variable`` columns.

The CSV is written as ``results.partial.csv`` (whole blocks of whole rows, one
``write`` each) and renamed to ``results.csv`` after an fsync when the
recorder closes, so ``results.csv`` is always complete and readable.  A write
that fails (full disk, quota, an I/O error) truncates the file back to its last
complete row, stops the run with :class:`ResultWriteError` (the summary says
why), and the file is still renamed: the rows up to there stay readable.
"""
from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

from .errors import CosimError

BLOCK_ROWS = 2000


class ResultWriteError(CosimError):
    """The results could not be written (full disk, read-only folder, ...): names the file and what was kept."""


def partial_path(path: Path) -> Path:
    return path.with_name(path.stem + ".partial" + path.suffix)
FLUSH_SECONDS = 1.0


class Result:
    """Recorded signals: ``result.time`` and ``result["comp.var"]`` are numpy arrays."""

    def __init__(self, columns: Sequence[str], data: np.ndarray, summary: Optional[dict] = None,
                 out_dir: Optional[Path] = None):
        self.columns = list(columns)
        self.data = data
        self._index = {c: i for i, c in enumerate(self.columns)}
        self.summary = summary or {}
        self.out_dir = out_dir

    @property
    def time(self) -> np.ndarray:
        return self.data[:, 0]

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.data[:, self._index[name]]
        except KeyError:
            import difflib

            close = difflib.get_close_matches(name, self.columns, n=3)
            hint = f" (did you mean {', '.join(close)}?)" if close else ""
            raise KeyError(f"{name!r} was not recorded{hint}") from None

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def final(self, name: str) -> float:
        return float(self[name][-1])

    @classmethod
    def from_csv(cls, path) -> "Result":
        """Read a results CSV; a last row cut short (a process killed mid-write) is left out."""
        path = Path(path)
        with open(path) as fh:
            text = fh.read()
        lines = text.split("\n")
        header = lines[0].strip().split(",")
        body = lines[1:]
        if body and body[-1] != "":  # no newline at the end: torn row
            body = body[:-1]
        rows = [ln for ln in body if ln.strip()]
        if rows and rows[-1].count(",") != len(header) - 1:
            rows = rows[:-1]
        data = np.loadtxt(rows, delimiter=",", ndmin=2) if rows else np.empty((0, len(header)))
        summary = {}
        sj = path.with_name("summary.json")
        if sj.exists():
            summary = json.loads(sj.read_text())
        return cls(header, data, summary, path.parent)


class Recorder:
    """Streams rows to ``results.csv`` and keeps them for the analysis."""

    def __init__(self, columns: Sequence[str], path: Optional[Path], keep: bool = True,
                 expected_rows: int = 0, precision: int = 12):
        self.columns = ["time"] + list(columns)
        self.path = Path(path) if path else None
        self.keep = keep
        n = len(self.columns)
        self._block = np.empty((BLOCK_ROWS, n))
        self._rows = 0
        self._blocks: List[np.ndarray] = []
        self._fmt = f"%.{precision}g"
        self._row_fmt = ",".join([self._fmt] * n) + "\n"
        self._last_flush = time.monotonic()
        self._fh = None
        self.last_row: Optional[np.ndarray] = None
        self.rows_written = 0   # rows recorded (kept in memory when keep=True)
        self.rows_on_disk = 0   # complete rows in the CSV
        self.write_error: Optional[str] = None
        self._good = 0          # bytes of the CSV that hold complete rows
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._partial = partial_path(self.path)
            self._fh = open(self._partial, "wb", buffering=0)
            self._write((",".join(self.columns) + "\n").encode())

    def _write(self, data: bytes) -> None:
        """Write all of ``data`` or, on failure, cut the file back to its last complete row and raise."""
        try:
            view = memoryview(data)
            while view:
                n = self._fh.write(view)
                view = view[n:]
        except OSError as exc:
            self.write_error = f"{exc.strerror or exc} ({self._partial})"
            try:
                os.ftruncate(self._fh.fileno(), self._good)
            except OSError:
                pass
            fh, self._fh = self._fh, None
            try:
                fh.close()
            except OSError:
                pass
            raise ResultWriteError(
                f"cannot write {self._partial}: {exc.strerror or exc}; the run stopped, the file keeps its "
                f"{self.rows_on_disk} complete rows" + ("; free some space or choose another --out"
                                                        if exc.errno in (28, 122) else "")) from None
        self._good += len(data)

    def row(self) -> np.ndarray:
        """The next row to fill in place (time first)."""
        if self._rows == BLOCK_ROWS:
            self._flush_block()
        r = self._block[self._rows]
        self._rows += 1
        return r

    def extend(self, rows: np.ndarray) -> None:
        """Append whole rows (time first), as if each had been filled through :meth:`row`."""
        i, n = 0, len(rows)
        while i < n:
            if self._rows == BLOCK_ROWS:
                self._flush_block()
            k = min(n - i, BLOCK_ROWS - self._rows)
            self._block[self._rows: self._rows + k] = rows[i: i + k]
            self._rows += k
            i += k

    def _flush_block(self) -> None:
        block = self._block[: self._rows]
        if self._rows:
            self.rows_written += self._rows
            self.last_row = block[-1].copy()
            if self.keep:
                self._blocks.append(block.copy())
            n = self._rows
            self._rows = 0
            self._last_flush = time.monotonic()
            if self._fh is not None:
                # what np.savetxt(fmt=self._fmt, delimiter=",") writes, row for row, in one % of the block
                self._write(((self._row_fmt * n) % tuple(block.ravel().tolist())).encode())
                self.rows_on_disk += n
        self._rows = 0
        self._last_flush = time.monotonic()

    def maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush > FLUSH_SECONDS:
            self._flush_block()

    def close(self) -> np.ndarray:
        """Write what is left, fsync, rename to the final name; returns the rows kept in memory.

        Raises :class:`ResultWriteError` if the last block cannot be written (the file is renamed
        anyway, holding its complete rows)."""
        error = None
        try:
            self._flush_block()
        except ResultWriteError as exc:
            error = exc
        if self.path is not None and getattr(self, "_partial", None) is not None:
            if self._fh is not None:
                try:
                    os.fsync(self._fh.fileno())
                except OSError as exc:
                    error = error or ResultWriteError(f"cannot fsync {self._partial}: {exc.strerror or exc}")
                self._fh.close()
                self._fh = None
            try:
                os.replace(self._partial, self.path)
                _fsync_dir(self.path.parent)
            except OSError as exc:
                error = error or ResultWriteError(f"cannot rename {self._partial} to {self.path.name}: "
                                                  f"{exc.strerror or exc}; the rows are in {self._partial}")
            self._partial = None
        if error is not None:
            self._close_error = error
        if self._blocks:
            return np.concatenate(self._blocks)
        return np.empty((0, len(self.columns)))

    def raise_close_error(self) -> None:
        err = getattr(self, "_close_error", None)
        if err is not None:
            self._close_error = None
            raise err


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_atomic(path, fill) -> None:
    """Write a text file atomically: ``fill(fh)`` writes into a temporary file beside it, which is
    fsynced and renamed over ``path`` (then the folder is fsynced).  A failure leaves the old file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w", newline="") as fh:
            fill(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
    _fsync_dir(path.parent)


def write_summary(path: Path, summary: dict) -> None:
    """Write JSON atomically (write, fsync, rename); non-finite floats become null."""

    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {str(k): clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        if isinstance(x, (np.floating,)):
            return clean(float(x))
        if isinstance(x, (np.integer,)):
            return int(x)
        if isinstance(x, np.ndarray):
            return clean(x.tolist())
        if isinstance(x, Path):
            return str(x)
        return x

    text = json.dumps(clean(summary), indent=2)
    write_atomic(path, lambda fh: fh.write(text))
