"""Reading recordings, whole or cut short by a crash, and mending the ones cut short.

A recording is read front to back, chunk by chunk, with each chunk's CRC checked, so a file
whose writer was killed reads up to its last complete chunk: the tear (a partial chunk, no
summary, no footer) ends the messages instead of raising. `repair` rewrites such a file as
a complete MCAP (summary, indexes, footer) that any MCAP tool opens directly.
"""

from __future__ import annotations

import logging
import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from server import __version__
from server.errors import InvalidInputError, NotFoundError
from server.recording._messages import decode

log = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"


class RecordedMessage(NamedTuple):
    """One message as stored: topic, ROS 2 type, log time [ns, robot time] and CDR bytes."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes

    @property
    def stamp_s(self) -> float:
        return self.log_time_ns * 1e-9

    def decoded(self) -> Any:
        """The message as a rosbags object of its ROS 2 type."""
        return decode(self.data, self.msgtype)


def is_complete(path: str | Path) -> bool:
    """True when the file ends with an MCAP footer (its writer finished it)."""
    with open(path, "rb") as fh:
        fh.seek(0, os.SEEK_END)
        if fh.tell() < 2 * len(MAGIC):
            return False
        fh.seek(-len(MAGIC), os.SEEK_END)
        return fh.read() == MAGIC


class Recording:
    """A recording file, read in file order (the writer's order: robot time, near enough).

    `truncated` is set once a read met the tear of a file cut short (after `messages()` or
    `records()` ran to their end).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise NotFoundError(f"recording '{self.path}' does not exist")
        with open(self.path, "rb") as fh:
            if fh.read(len(MAGIC)) != MAGIC:
                raise InvalidInputError(f"'{self.path}' is not an MCAP file")
        self.complete = is_complete(self.path)
        self.truncated = False

    def records(self) -> Iterator[Schema | Channel | Message | Metadata]:
        """Schemas, channels, messages and metadata, in file order, up to a tear."""
        with open(self.path, "rb") as fh:
            reader = StreamReader(fh, skip_magic=False, validate_crcs=True)
            it = iter(reader.records)
            while True:
                try:
                    record = next(it)
                except StopIteration:
                    return
                except Exception as exc:  # a torn tail fails in the reader, the decompressor
                    # or the CRC check, depending on where the writer stopped
                    self.truncated = True
                    log.info(
                        "recording %s ends early (cut short): %s",
                        self.path,
                        exc or type(exc).__name__,
                    )
                    return
                if isinstance(record, Schema | Channel | Message | Metadata):
                    yield record
                elif isinstance(record, Footer):
                    return

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RecordedMessage]:
        """The messages (on `topics` only, if given), in file order, up to a tear."""
        wanted = None if topics is None else set(topics)
        schemas: dict[int, str] = {}
        channels: dict[int, tuple[str, str]] = {}
        for record in self.records():
            if isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Channel):
                channels[record.id] = (record.topic, schemas.get(record.schema_id, ""))
            elif isinstance(record, Message):
                topic, msgtype = channels[record.channel_id]
                if wanted is None or topic in wanted:
                    yield RecordedMessage(topic, msgtype, record.log_time, record.data)

    def metadata(self) -> dict[str, dict[str, str]]:
        """The MCAP metadata records by name (written at the start of a recording)."""
        out: dict[str, dict[str, str]] = {}
        for record in self.records():
            if isinstance(record, Metadata):
                out[record.name] = dict(record.metadata)
            elif isinstance(record, Message):
                break  # metadata comes first
        return out


def repair(path: str | Path) -> int | None:
    """Rewrite a recording cut short as a complete MCAP, in place (atomically).

    Returns the number of messages kept, or None when the file was complete already.
    """
    path = Path(path)
    if is_complete(path):
        return None
    recording = Recording(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    kept = 0
    try:
        with os.fdopen(fd, "wb") as fh:
            writer = Writer(fh, compression=CompressionType.ZSTD)
            writer.start(profile="ros2", library=f"seagrasp {__version__} (repaired)")
            schema_ids: dict[int, int] = {}
            channel_ids: dict[int, int] = {}
            for record in recording.records():
                if isinstance(record, Schema) and record.id not in schema_ids:
                    schema_ids[record.id] = writer.register_schema(
                        record.name, record.encoding, record.data
                    )
                elif isinstance(record, Channel) and record.id not in channel_ids:
                    channel_ids[record.id] = writer.register_channel(
                        record.topic,
                        record.message_encoding,
                        schema_ids.get(record.schema_id, 0),
                        dict(record.metadata),
                    )
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, dict(record.metadata))
                elif isinstance(record, Message) and record.channel_id in channel_ids:
                    writer.add_message(
                        channel_ids[record.channel_id],
                        record.log_time,
                        record.data,
                        record.publish_time,
                        record.sequence,
                    )
                    kept += 1
            writer.add_metadata(
                "seagrasp.repaired",
                {"reason": "the recording was cut short (crash)", "messages_kept": str(kept)},
            )
            writer.finish()
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return kept
