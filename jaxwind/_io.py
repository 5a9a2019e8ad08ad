"""Files that are complete or absent: every result is written to a uniquely named temporary file
in its own folder, flushed to disk and renamed over its target (an atomic step on POSIX), so an
interrupted or failed write (Ctrl-C, a killed process, a full disk) never leaves a truncated file
under the final name."""

from __future__ import annotations

import contextlib
import errno
import os
import uuid
from pathlib import Path
from typing import Callable


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - a platform without directory handles
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def atomic_write(path, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp_path)`` and move the finished file onto ``path``; the temporary file is
    removed if anything fails. A full disk raises ``OSError(ENOSPC)`` naming the file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        write(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError) and exc.errno == errno.ENOSPC:
            raise OSError(errno.ENOSPC, f"no space left on the device while writing {path}; finished files are "
                                        "kept: free some space and run the same command again") from None
        raise
    _fsync_dir(path.parent)
    return path


def write_text(path, text: str) -> Path:
    """``Path.write_text``, atomically."""
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def write_bytes(path, data: bytes) -> Path:
    return atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))


def write_csv(path, frame) -> Path:
    """A DataFrame as CSV without its index, atomically, through Arrow's C++ writer: every float the
    shortest text that reads back to the same value in its own precision (float32 channels as float32),
    about ten times faster than ``DataFrame.to_csv`` (a 1,400 s trajectory: 0.7 s against 8 s)."""
    import pyarrow as pa
    import pyarrow.csv as pcsv

    table = pa.Table.from_pandas(frame, preserve_index=False)
    options = pcsv.WriteOptions(quoting_style="needed")
    return atomic_write(path, lambda tmp: pcsv.write_csv(table, str(tmp), write_options=options))


def save_figure(fig, path, **kwargs) -> Path:
    """``fig.savefig(path, **kwargs)``, atomically (the format from the file's suffix)."""
    fmt = Path(path).suffix.lstrip(".") or "png"
    return atomic_write(path, lambda tmp: fig.savefig(tmp, format=fmt, **kwargs))


def write_parquet(path, frame, metadata: dict = None) -> Path:
    """A DataFrame to Parquet, atomically; ``metadata`` (str -> str) joins the file's key-value
    metadata (read back with ``read_parquet_metadata``)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    def write(tmp):
        table = pa.Table.from_pandas(frame, preserve_index=False)
        if metadata:
            meta = dict(table.schema.metadata or {})
            meta.update({k.encode(): v.encode() for k, v in metadata.items()})
            table = table.replace_schema_metadata(meta)
        pq.write_table(table, tmp)

    return atomic_write(path, write)


def read_parquet_metadata(path) -> dict:
    """The key-value metadata of a Parquet file (str -> str), without reading its data."""
    import pyarrow.parquet as pq

    meta = pq.read_schema(path).metadata or {}
    return {k.decode(): v.decode() for k, v in meta.items() if not k.startswith(b"pandas")}


def read_text(path, what: str = "file", encoding: str = "utf-8") -> str:
    """The text of ``path``, or a ``ValueError`` that names the file and what is wrong: missing, a
    folder, not text in ``encoding``, unreadable."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{what} {path} is a folder, not a file")
    if not path.is_file():
        raise ValueError(f"{what} {path} does not exist")
    try:
        return path.read_text(encoding=encoding)
    except UnicodeDecodeError:
        raise ValueError(f"{what} {path}: not a text file ({encoding})") from None
    except OSError as exc:
        raise ValueError(f"{what} {path}: cannot be read ({exc.strerror or exc})") from None


def read_toml(path, what: str = "file") -> dict:
    """A TOML file as a dict, or a ``ValueError`` naming the file and what is wrong with it."""
    try:  # Python >= 3.11
        import tomllib
    except ModuleNotFoundError:  # pragma: no cover
        import tomli as tomllib

    text = read_text(path, what)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{what} {path}: not valid TOML: {exc}") from None


def check_output_folder(out, what: str = "--out", create: bool = True) -> Path:
    """``out`` as a folder that exists or can be made and written, else a ``ValueError`` naming it.
    With ``create=False`` nothing is made: the folder or its nearest existing parent is checked."""
    out = Path(out)
    existing = next((p for p in [out, *out.parents] if p.exists()), Path("."))
    if not existing.is_dir():
        raise ValueError(f"{what} {out}: {existing} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ValueError(f"{what} {out}: {existing} is not writable")
    if not create:
        # access() says yes for root almost everywhere (also in /proc or a read-only mount): make and
        # remove a folder there, so that a folder that cannot be made fails now, not after the run
        import tempfile

        try:
            os.rmdir(tempfile.mkdtemp(prefix=".jaxwind-probe-", dir=existing))
        except OSError as exc:
            raise ValueError(f"{what} {out}: a folder cannot be made in {existing} "
                             f"({exc.strerror or exc})") from None
        return out
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{what} {out}: cannot create the folder ({exc.strerror})") from None
    return out


def check_csv_fields(path, what: str, comment: str = "#") -> None:
    """Raise a ``ValueError`` naming the first row of CSV file ``path`` whose number of fields is not
    the header's (a stray comma, an extra or a missing value), which a parser would otherwise read
    as a shifted column or an index."""
    import csv

    with open(path, newline="", encoding="utf-8", errors="replace") as fh:
        header = None
        for lineno, line in enumerate(fh, start=1):
            text = line.split(comment, 1)[0] if comment else line
            if not text.strip():
                continue
            fields = next(csv.reader([text]))
            if header is None:
                header = fields
                continue
            if len(fields) != len(header):
                extra = "an extra field" if len(fields) > len(header) else "a missing field"
                raise ValueError(f"{what}: line {lineno} has {len(fields)} fields ({text.strip()!r}) but the header "
                                 f"{','.join(h.strip() for h in header)!r} has {len(header)}: {extra} (a stray comma?)")
