"""A recording on disk: HDF5 written in SWMR mode, so that a crash leaves a readable file.

Layout (daq/channels.py gives the tables and channels)::

    /                       attrs: format, metadata (program TOML, configuration JSON, bus, DBC...)
    /<table>/<channel>      1-D, chunked, growing; attrs unit, description

Every table is created, with all metadata, before the file enters SWMR mode (single writer,
multiple readers): from then on HDF5 only appends, and each :meth:`RecordingWriter.flush` leaves
the file consistent on disk. A writer killed by ``kill -9`` loses at most the rows after its last
flush; :func:`read_recording` opens such a file (and one still being written) as a SWMR reader.
Memory is flat: rows wait in a bounded block per table (``block_rows``) between flushes, and
the chunk cache holds a few chunks per dataset.

Why HDF5 and not MDF4 (asammdf): asammdf builds a measurement in memory (or temporary files) and
writes a valid file when it is saved, so a crash mid-test leaves nothing readable; HDF5's SWMR
is made for a long acquisition that a reader follows while it runs.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from daq.channels import TABLES, Channel

FORMAT = "force-bench recording 1"
COMPRESSION = {"shuffle": True, "compression": "gzip", "compression_opts": 1}


class RecordingError(RuntimeError):
    """A file that is not a recording of this format (the message names the file and the problem)."""


class RecordingWriter:
    """Append rows (:meth:`append`), :meth:`flush` them to disk, :meth:`close` at the end.

    ``metadata``: text attributes of the file (e.g. ``program``: the program file's TOML,
    ``configuration``: the controller configuration as JSON); fixed once the file is open.
    """

    def __init__(self, path: Path | str, metadata: dict[str, str], *, block_rows: int = 1000,
                 tables: dict[str, tuple[Channel, ...]] = TABLES):
        self.path = Path(path)
        self.block_rows = block_rows
        self.tables = tables
        # A chunk cache of a few chunks per dataset: rows are written a block at a time, never read
        # back, and HDF5's default cache grew the process by ~120 MB over an hour (benchmarks/bench_daq.py).
        self._file = h5py.File(self.path, "w", libver="latest", rdcc_nbytes=4 * 8 * block_rows)
        self._file.attrs["format"] = FORMAT
        for key, value in metadata.items():
            self._file.attrs[key] = str(value)
        self._datasets: dict[str, list[h5py.Dataset]] = {}
        for table, channels in tables.items():
            group = self._file.create_group(table)
            datasets = []
            for channel in channels:
                ds = group.create_dataset(channel.name, shape=(0,), maxshape=(None,), dtype=channel.dtype,
                                          chunks=(block_rows,), **COMPRESSION)
                ds.attrs["unit"] = channel.unit
                ds.attrs["description"] = channel.description
                datasets.append(ds)
            self._datasets[table] = datasets
        self._file.swmr_mode = True
        self._blocks: dict[str, list[tuple]] = {table: [] for table in tables}
        self.rows = {table: 0 for table in tables}  # rows on disk

    def append(self, table: str, row: tuple) -> None:
        """One row of ``table``, its values in the table's channel order (a row of another width
        is refused: the file's columns would no longer line up)."""
        if len(row) != len(self.tables[table]):
            raise ValueError(f"a row of table {table!r} has {len(row)} values, not the table's "
                             f"{len(self.tables[table])}: {', '.join(c.name for c in self.tables[table])}")
        block = self._blocks[table]
        block.append(row)
        if len(block) >= self.block_rows:
            self._write(table)

    def flush(self) -> None:
        """Every held row to disk; the file is consistent afterwards (a reader sees the rows)."""
        for table in self.tables:
            self._write(table)

    def close(self) -> None:
        if self._file is None:
            return
        self.flush()
        self._file.close()
        self._file = None

    def _write(self, table: str) -> None:
        block = self._blocks[table]
        if not block:
            return
        n, m = self.rows[table], len(block)
        columns = list(zip(*block))
        for ds, values in zip(self._datasets[table], columns):
            ds.resize((n + m,))
            ds[n:] = np.asarray(values, dtype=ds.dtype)
            ds.flush()
        self.rows[table] = n + m
        block.clear()

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(frozen=True)
class Recording:
    """A recording read back: ``tables[table][channel]`` a numpy array (SI), ``units`` likewise."""

    path: Path
    metadata: dict[str, str]
    tables: dict[str, dict[str, np.ndarray]]
    units: dict[str, dict[str, str]]

    def __getitem__(self, table: str) -> dict[str, np.ndarray]:
        return self.tables[table]

    @property
    def configuration(self) -> dict:
        return json.loads(self.metadata.get("configuration", "{}"))


def read_recording(path: Path | str, *, tables: tuple[str, ...] | None = None) -> Recording:
    """Read a recording (closed, being written, or left by a crash) in full; RecordingError if
    it is not one. ``tables``: only these."""
    path = Path(path)
    try:
        handle = h5py.File(path, "r", libver="latest", swmr=True)
    except (OSError, ValueError) as exc:
        raise RecordingError(f"{path}: not a readable HDF5 file ({exc})") from exc
    with handle as f:
        if f.attrs.get("format") != FORMAT:
            raise RecordingError(f"{path}: not a recording (format {f.attrs.get('format')!r}, expected {FORMAT!r})")
        metadata = {key: str(value) for key, value in f.attrs.items()}
        data: dict[str, dict[str, np.ndarray]] = {}
        units: dict[str, dict[str, str]] = {}
        for table in tables or tuple(f.keys()):
            if table not in f:
                raise RecordingError(f"{path}: no table {table!r}")
            group = f[table]
            columns = {}
            for name, ds in group.items():
                ds.refresh()
                columns[name] = ds[()]
            # A crash between the column writes of one block: the shortest column is what is whole.
            n = min((len(v) for v in columns.values()), default=0)
            data[table] = {name: values[:n] for name, values in columns.items()}
            units[table] = {name: str(group[name].attrs.get("unit", "")) for name in group}
    return Recording(path=path, metadata=metadata, tables=data, units=units)
