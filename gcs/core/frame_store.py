"""A table of float64 rows with named columns, appended one row per frame, bounded in memory.

`FrameStore` keeps one preallocated block of `block_rows` rows. When the block is full:

- with a `spill_path` (the realtime station, which flies for as long as it is told) the
  block is appended to that file as raw float64 (native byte order, row after row, the
  columns in `columns` order) and flushed, and the block is reused: memory stays at one
  block however long the flight, and a crash loses at most the rows of the live block;
- without one (the lockstep evaluator) the block is kept and a fresh one allocated, so
  the rows stay in memory as numpy blocks (8 bytes a value instead of a Python float in
  a tuple).

The spill file is only created once the first block is full. `array()` reads it back and
appends the live block; `load_spill()` brings the spilled rows back into memory and
deletes the file (the end of a flight, once its files are written). `read_spill` reads a
spill file left by a crashed run.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

DEFAULT_BLOCK_ROWS = 4096  # 41 s of frames at 100 Hz; 13 columns: 426 kB a block


def read_spill(path: str | Path, n_columns: int) -> np.ndarray:
    """The rows of a spill file, shape (rows, n_columns); a torn last row is dropped."""
    flat = np.fromfile(path, dtype=np.float64)
    whole = flat.size - flat.size % n_columns
    return flat[:whole].reshape(-1, n_columns)


class FrameStore:
    """Rows of `len(columns)` float64 values; see the module docstring."""

    def __init__(
        self,
        columns: Sequence[str],
        *,
        spill_path: str | Path | None = None,
        block_rows: int | None = None,
    ) -> None:
        if block_rows is None:
            block_rows = DEFAULT_BLOCK_ROWS
        if block_rows < 1:
            raise ValueError("block_rows must be at least 1")
        self.columns = tuple(columns)
        self.block_rows = block_rows
        self.spill_path = Path(spill_path) if spill_path is not None else None
        self._index = {name: i for i, name in enumerate(self.columns)}
        self._width = len(self.columns)
        self._kept: list[np.ndarray] = []  # earlier rows held in memory, oldest first
        self._kept_rows = 0
        self._block = np.empty((block_rows, len(self.columns)), dtype=np.float64)
        self._fill = 0  # rows used in the live block
        self._spilled = 0  # rows in the spill file, all older than the kept ones
        self._spill_fh: BinaryIO | None = None
        self._memory_only = False
        # Set when a spill write failed (a full disk): the flight goes on in memory.
        self.write_error: str | None = None

    # ------------------------------------------------------------------ writing

    def append(self, row: Sequence[float]) -> None:
        """One row, `len(columns)` numbers (ValueError for any other length)."""
        if len(row) != self._width:  # numpy would broadcast a row of one
            raise ValueError(f"a row of {len(row)} values for {self._width} columns")
        self._block[self._fill] = row
        self._fill += 1
        if self._fill == self.block_rows:
            self._block_full()

    def _block_full(self) -> None:
        if self.spill_path is None or self._memory_only:
            self._keep(self._block)
            self._block = np.empty_like(self._block)
        else:
            try:
                if self._spill_fh is None:
                    # A new file for the first block, appended to after a close().
                    mode = "ab" if self._spilled else "wb"
                    self._spill_fh = open(self.spill_path, mode)  # noqa: SIM115 (closed in close())
                self._block.tofile(self._spill_fh)
                self._spill_fh.flush()
            except OSError as exc:  # a full disk: keep the rows in memory from here on
                self._spill_failed(exc)
            else:
                self._spilled += self.block_rows
        self._fill = 0

    def _spill_failed(self, exc: OSError) -> None:
        """The rows already spilled stay in the file (`_spilled` counts only whole blocks
        written, so a torn block is never read); this block and all later ones are kept in
        memory, as without a spill path. `write_error` says what happened."""
        self.write_error = f"{self.spill_path}: {exc.strerror or exc}"
        if self._spill_fh is not None:
            with contextlib.suppress(OSError):
                self._spill_fh.close()
            self._spill_fh = None
        self._keep(self._block)
        self._block = np.empty_like(self._block)
        self._memory_only = True

    def _keep(self, rows: np.ndarray) -> None:
        if len(rows):
            self._kept.append(rows)
            self._kept_rows += len(rows)

    # ------------------------------------------------------------------ reading

    def __len__(self) -> int:
        return self._spilled + self._kept_rows + self._fill

    @property
    def rows_in_memory(self) -> int:
        """Rows held in RAM: the live block's and, without a spill path, the earlier ones."""
        return self._kept_rows + self._fill

    @property
    def spilled_rows(self) -> int:
        return self._spilled

    @property
    def memory_bytes(self) -> int:
        """Bytes of the numpy buffers this store holds (allocated, not only used)."""
        return self._block.nbytes + sum(b.nbytes for b in self._kept)

    def array(self) -> np.ndarray:
        """All rows, shape (len(self), len(columns)), a new array."""
        parts = []
        if self._spilled:
            parts.append(self._read_spilled())
        parts.extend(self._kept)
        parts.append(self._block[: self._fill])
        return np.concatenate(parts) if len(parts) > 1 else parts[0].copy()

    def column(self, name: str) -> np.ndarray:
        return self.array()[:, self._index[name]]

    def __array__(self, dtype: Any = None, copy: bool | None = None) -> np.ndarray:
        a = self.array()
        return a if dtype is None else a.astype(dtype, copy=False)

    def __getitem__(self, index: int) -> tuple[float, ...]:
        """Row `index` (negative counts from the end) as a tuple of floats."""
        n = len(self)
        i = index + n if index < 0 else index
        if not 0 <= i < n:
            raise IndexError(f"row {index} of {n}")
        if i >= n - self._fill:
            return tuple(self._block[i - (n - self._fill)].tolist())
        if i < self._spilled:
            row = np.fromfile(
                self.spill_path,  # type: ignore[arg-type]
                dtype=np.float64,
                count=len(self.columns),
                offset=i * len(self.columns) * 8,
            )
            return tuple(row.tolist())
        i -= self._spilled
        for rows in self._kept:
            if i < len(rows):
                return tuple(rows[i].tolist())
            i -= len(rows)
        raise AssertionError("unreachable: row index within len(self)")

    def _read_spilled(self) -> np.ndarray:
        assert self.spill_path is not None
        return read_spill(self.spill_path, len(self.columns))[: self._spilled]

    # ------------------------------------------------------------------ the end

    def load_spill(self, *, delete: bool = True) -> None:
        """Bring the spilled rows back into memory and delete the spill file (unless
        `delete` is False: the file whose rows could not be saved elsewhere stays).

        From then on the store keeps all rows in memory (as without a spill path): the end
        of a flight, once its files are written, when its results are still wanted.
        """
        if self.spill_path is None:
            return
        spilled = self._read_spilled() if self._spilled else None
        self.close()
        path, self.spill_path = self.spill_path, None
        if delete:
            path.unlink(missing_ok=True)
        if spilled is not None:
            self._kept = [spilled, *self._kept]
            self._kept_rows += len(spilled)
            self._spilled = 0

    def close(self) -> None:
        """Close the spill file (it stays on disk)."""
        if self._spill_fh is not None:
            self._spill_fh.close()
            self._spill_fh = None

    # ------------------------------------------------------------- copy, pickle

    def __getstate__(self) -> dict[str, Any]:
        # An open spill file cannot travel: a copy holds all its rows in memory.
        return {"columns": self.columns, "block_rows": self.block_rows, "rows": self.array()}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["columns"], block_rows=state["block_rows"])  # type: ignore[misc]
        self._keep(state["rows"])
