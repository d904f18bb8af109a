"""Reads sgtm MCAP recordings, complete or cut short by a crash."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from typing import Iterator

from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Footer

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True)
class Record:
    key: str
    schema: str  # schema name ("" when the key's type was unknown)
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes


class RecordingError(RuntimeError):
    pass


def is_complete(path: str) -> bool:
    """A finished MCAP file ends with the magic after its footer."""
    size = os.path.getsize(path)
    if size < 2 * len(MCAP_MAGIC):
        return False
    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
        f.seek(-len(MCAP_MAGIC), os.SEEK_END)
        tail = f.read()
    return head == MCAP_MAGIC and tail == MCAP_MAGIC


def _check_header(path: str) -> None:
    if not os.path.exists(path):
        raise RecordingError(f"{path}: no such file")
    with open(path, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise RecordingError(f"{path}: not an MCAP file (bad magic)")


class Recording:
    """One recording. Iterating gives Records in log-time order (a cut file: in file order,
    which is receive order, and so log-time order too)."""

    def __init__(self, path: str, validate_crcs: bool = False):
        _check_header(path)
        self.path = path
        self.complete = is_complete(path)
        self.validate_crcs = validate_crcs
        self.truncated_error: str = ""  # what stopped the read of a cut file

    def __iter__(self) -> Iterator[Record]:
        with open(self.path, "rb") as f:
            if self.complete:
                reader = make_reader(f, validate_crcs=self.validate_crcs)
                for schema, channel, msg in reader.iter_messages(log_time_order=True):
                    yield Record(channel.topic, schema.name if schema else "", msg.log_time,
                                 msg.publish_time, msg.sequence, msg.data)
                return
            yield from self._iter_cut(f)

    def _iter_cut(self, f) -> Iterator[Record]:
        reader = NonSeekingReader(f, validate_crcs=self.validate_crcs)
        try:
            for schema, channel, msg in reader.iter_messages(log_time_order=False):
                yield Record(channel.topic, schema.name if schema else "", msg.log_time,
                             msg.publish_time, msg.sequence, msg.data)
        except Exception as e:  # whatever breaks the read of the torn last chunk ends the file
            self.truncated_error = f"{type(e).__name__}: {e}"

    def read_metadata(self) -> dict[str, dict[str, str]]:
        """The file's metadata records, also from a cut file."""
        out: dict[str, dict[str, str]] = {}
        with open(self.path, "rb") as f:
            if self.complete:
                for rec in make_reader(f).iter_metadata():
                    out[rec.name] = dict(rec.metadata)
                return out
            from mcap.records import Metadata
            from mcap.stream_reader import StreamReader

            try:
                for rec in StreamReader(f, skip_magic=False).records:
                    if isinstance(rec, Metadata):
                        out[rec.name] = dict(rec.metadata)
                    elif isinstance(rec, Footer):
                        break
            except Exception:
                pass
        return out


def warn_if_cut(rec: Recording) -> None:
    if not rec.complete:
        msg = f"warning: {rec.path} was not finished (recorder killed?); read up to its last complete chunk"
        if rec.truncated_error:
            msg += f" ({rec.truncated_error})"
        print(msg, file=sys.stderr)
