"""Recordings: plain CSV with a header row, and a JSON sidecar for metadata.

Times are in seconds (column ``t``), angles in radians, one row per sample.
:class:`RecordingWriter` writes incrementally and flushes every row, so a run
that is interrupted (Ctrl-C, a lost port) keeps every sample taken so far;
the sidecar is written at the start and rewritten at close with the final
metadata. :func:`read_recording` checks what a user's file really holds and
fails with a message naming the problem.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np


class RecordingError(ValueError):
    """A recording file cannot be used; the message says why and what to do."""


def sidecar_path(path: str | Path) -> Path:
    """The JSON sidecar beside a CSV: ``run.csv`` -> ``run.json``."""
    p = Path(path)
    return p.with_suffix(".json") if p.suffix.lower() == ".csv" else p.with_name(p.name + ".json")


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def dumps(obj: Any, **kwargs: Any) -> str:
    """``json.dumps`` that also takes numpy arrays and scalars, and paths."""
    return json.dumps(obj, default=_jsonable, **kwargs)


class RecordingWriter:
    """Write a recording row by row.

    Parameters
    ----------
    path : str or Path
        CSV file to create (its folder is created if needed).
    columns : sequence of str
        Column names; ``t`` (s) should come first.
    metadata : mapping, optional
        Written to the JSON sidecar now and again at :meth:`close`.

    Examples
    --------
    >>> with RecordingWriter("run.csv", ["t", "q"], {"units": "s, rad"}) as rec:  # doctest: +SKIP
    ...     rec.write_row([0.0, 2.61])
    """

    def __init__(
        self,
        path: str | Path,
        columns: Sequence[str],
        metadata: Mapping[str, Any] | None = None,
    ) -> None:
        self.path = Path(path)
        self.columns = list(columns)
        self.metadata: dict[str, Any] = dict(metadata or {})
        self.rows = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = self.path.open("w", newline="")
        self._csv = csv.writer(self._fh)
        self._csv.writerow(self.columns)
        self._fh.flush()
        self._write_sidecar(complete=False)

    def _write_sidecar(self, complete: bool) -> None:
        meta = dict(self.metadata)
        meta.update({"columns": self.columns, "rows": self.rows, "complete": complete})
        sidecar_path(self.path).write_text(dumps(meta, indent=2) + "\n")

    def write_row(self, values: Iterable[Any]) -> None:
        """Append one row (numbers are written with full precision; None -> empty)."""
        out = []
        for v in values:
            if v is None or (isinstance(v, float) and math.isnan(v)):
                out.append("")
            elif isinstance(v, float | np.floating):
                out.append(repr(float(v)))
            else:
                out.append(v)
        if len(out) != len(self.columns):
            raise ValueError(f"row has {len(out)} values, the recording has {len(self.columns)}")
        self._csv.writerow(out)
        self._fh.flush()
        self.rows += 1

    def close(self, **final_metadata: Any) -> None:
        """Close the CSV and rewrite the sidecar with ``complete: true``."""
        if self._fh.closed:
            return
        self.metadata.update(final_metadata)
        self._fh.close()
        self._write_sidecar(complete=True)

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is not None:
            self.metadata.setdefault("stopped_by", exc_type.__name__)
        self.close()


def write_recording(
    path: str | Path,
    columns: Mapping[str, Sequence[float] | np.ndarray],
    metadata: Mapping[str, Any] | None = None,
) -> None:
    """Write whole columns at once (same format as :class:`RecordingWriter`)."""
    names = list(columns)
    arrays = [np.asarray(columns[n]) for n in names]
    lengths = {len(a) for a in arrays}
    if len(lengths) > 1:
        raise ValueError(
            f"columns differ in length: {dict(zip(names, map(len, arrays), strict=True))}"
        )
    with RecordingWriter(path, names, metadata) as rec:
        for row in zip(*arrays, strict=True):
            rec.write_row(row)


@dataclass(frozen=True)
class Recording:
    """A recording read back: numeric columns by name, and the sidecar.

    Empty cells read as NaN (a missing sample).
    """

    path: Path
    columns: dict[str, np.ndarray]
    metadata: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __len__(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0


def read_recording(
    path: str | Path,
    required: Sequence[str] = ("t",),
    *,
    any_of: Sequence[Sequence[str]] = (),
) -> Recording:
    """Read a CSV recording and its sidecar (if any).

    Parameters
    ----------
    path : str or Path
        The CSV file: a header row, then comma-separated numbers.
    required : sequence of str
        Columns that must be present.
    any_of : sequence of sequences of str
        Groups of which at least one column must be present (for example
        ``[("q", "omega")]``).

    Raises
    ------
    RecordingError
        File missing, no header, a required column missing, a cell that is
        not a number. The message names the file, the column and the line.
    """
    p = Path(path)
    try:
        fh = p.open(newline="")
    except OSError as exc:
        raise RecordingError(f"cannot read {p}: {exc.strerror or exc}") from exc
    with fh:
        reader = csv.reader(fh)
        try:
            header = next(reader)
        except StopIteration:
            raise RecordingError(f"{p} is empty: expected a header row such as 't,q'") from None
        header = [h.strip() for h in header]
        missing = [c for c in required if c not in header]
        if missing:
            raise RecordingError(
                f"{p} has no column {', '.join(repr(m) for m in missing)} "
                f"(columns found: {', '.join(header) or 'none'})"
            )
        for group in any_of:
            if not any(c in header for c in group):
                raise RecordingError(
                    f"{p} needs one of the columns {' or '.join(repr(c) for c in group)} "
                    f"(columns found: {', '.join(header)})"
                )
        data: list[list[float]] = [[] for _ in header]
        for lineno, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != len(header):
                raise RecordingError(
                    f"{p} line {lineno}: {len(row)} values, the header has {len(header)}"
                )
            for j, cell in enumerate(row):
                cell = cell.strip()
                if cell == "":
                    data[j].append(math.nan)
                    continue
                try:
                    data[j].append(float(cell))
                except ValueError:
                    data[j].append(math.nan)
                    if header[j] in required or any(header[j] in g for g in any_of):
                        raise RecordingError(
                            f"{p} line {lineno}: column {header[j]!r} holds {cell!r}, not a number"
                        ) from None
    columns = {name: np.asarray(col, dtype=float) for name, col in zip(header, data, strict=True)}
    meta: dict[str, Any] = {}
    side = sidecar_path(p)
    if side.exists():
        try:
            loaded = json.loads(side.read_text())
            if isinstance(loaded, dict):
                meta = loaded
        except (OSError, json.JSONDecodeError):
            meta = {}
    return Recording(path=p, columns=columns, metadata=meta)
