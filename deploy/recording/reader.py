"""Reading a flight log back: `FlightLog.open(path)`, messages decoded in log-time order, run metadata.

JSON channels decode to dicts, Foxglove typed channels to protobuf objects built from the schemas in the
file (mcap-protobuf-support), so the reader needs nothing but the file. A log that is truncated or
corrupt is refused with a FlightLogError that names the file and suggests `cfswarm recover`.
"""

from __future__ import annotations

import base64
import json
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import numpy as np
from mcap.decoder import DecoderFactory
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from zstandard import ZstdError

from cfswarm.deploy.recording import recorder

# What the mcap package raises on bytes that are not a valid MCAP stream (zstd: a damaged chunk body).
_FORMAT_ERRORS = (McapError, struct.error, EOFError, ValueError, OSError, ZstdError)


class FlightLogError(RuntimeError):
    """A flight log that cannot be read; the message names the file and what to do."""


def decode_json(data: bytes) -> Any:
    """A JSON channel's message, with recorder.encode_json's packed arrays back as (read-only) numpy arrays."""
    return json.loads(data, object_hook=_unpack_array)


def _unpack_array(value: dict) -> Any:
    if value.keys() == recorder.PACKED_ARRAY_KEYS:
        raw = base64.b64decode(value["base64"])
        return np.frombuffer(raw, dtype=np.dtype(value["dtype"])).reshape(value["shape"])
    return value


class _JsonDecoderFactory(DecoderFactory):
    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[bytes], Any] | None:
        return decode_json if message_encoding == "json" else None


@dataclass(frozen=True)
class ChannelInfo:
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes


@dataclass(frozen=True)
class LogMessage:
    topic: str
    log_time_ns: int
    data: Any  # dict for a JSON channel, a protobuf message for a Foxglove typed channel


def _recover_hint(path: Path) -> str:
    return f"run `cfswarm recover {path}` to salvage what it holds into a new file"


class FlightLog:
    """An open flight log. Use as a context manager or call close()."""

    def __init__(self, path: Path, stream: Any, reader: SeekingReader, summary: Any) -> None:
        self.path = path
        self._stream = stream
        self._reader = reader
        self._summary = summary
        self.channels: dict[str, ChannelInfo] = {}
        for channel in summary.channels.values():
            schema = summary.schemas.get(channel.schema_id)
            self.channels[channel.topic] = ChannelInfo(
                channel.topic,
                channel.message_encoding,
                schema.name if schema else "",
                schema.encoding if schema else "",
                schema.data if schema else b"",
            )
        statistics = summary.statistics
        self.message_counts: dict[str, int] = {
            summary.channels[cid].topic: count for cid, count in statistics.channel_message_counts.items()
        }
        self.start_ns: int = statistics.message_start_time
        self.end_ns: int = statistics.message_end_time

    @classmethod
    def open(cls, path: str | Path) -> FlightLog:
        path = Path(path)
        if not path.is_file():
            raise FlightLogError(f"{path}: no such flight log")
        stream = path.open("rb")
        try:
            reader = SeekingReader(stream, validate_crcs=True,
                                   decoder_factories=[_JsonDecoderFactory(), ProtobufDecoderFactory()])
            summary = reader.get_summary()
        except _FORMAT_ERRORS as error:
            stream.close()
            raise FlightLogError(
                f"{path} is not a complete MCAP file ({error}): it is truncated, corrupt, or its writer "
                f"was killed before it wrote the index; {_recover_hint(path)}"
            ) from error
        if summary is None or summary.statistics is None:
            stream.close()
            raise FlightLogError(f"{path} has no summary section (its writer did not finish); {_recover_hint(path)}")
        return cls(path, stream, reader, summary)

    def close(self) -> None:
        self._stream.close()

    def __enter__(self) -> FlightLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- messages --------------------------------------------------------------------------------------------
    def messages(
        self, topics: Iterable[str] | None = None, *, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[LogMessage]:
        """Messages of `topics` (all when None) with start_ns <= log time < end_ns, decoded, in log-time order."""
        wanted = None if topics is None else list(topics)
        decoded = self._reader.iter_decoded_messages(wanted, log_time_order=True,
                                                     starting_at=start_ns, ending_before=end_ns)
        for _, channel, message, data in self._guard(decoded):
            yield LogMessage(channel.topic, message.log_time, data)

    def raw_messages(self, topics: Iterable[str] | None = None) -> Iterator[tuple[ChannelInfo, int, bytes]]:
        """(channel, log time, encoded bytes) in log-time order, for copying a log without decoding it."""
        wanted = None if topics is None else list(topics)
        for _, channel, message in self._guard(self._reader.iter_messages(wanted, log_time_order=True)):
            yield self.channels[channel.topic], message.log_time, message.data

    def _guard(self, records: Iterator[Any]) -> Iterator[Any]:
        try:
            yield from records
        except _FORMAT_ERRORS as error:
            raise FlightLogError(f"{self.path} is corrupt inside its data ({error}); {_recover_hint(self.path)}") from error

    # -- metadata ----------------------------------------------------------------------------------------------
    def metadata(self) -> dict[str, dict[str, str]]:
        """The file's metadata records by name (a later record of the same name wins)."""
        try:
            return {record.name: dict(record.metadata) for record in self._reader.iter_metadata()}
        except _FORMAT_ERRORS as error:
            raise FlightLogError(f"{self.path}: unreadable metadata ({error}); {_recover_hint(self.path)}") from error

    def run_info(self) -> recorder.RunInfo:
        """The run's configuration, seeds, software version and start times, as the recorder wrote them."""
        metadata = self.metadata()
        try:
            run = metadata[recorder.RUN_METADATA]
            config = json.loads(metadata[recorder.CONFIG_METADATA]["json"])
            seeds = {name: int(seed) for name, seed in metadata.get(recorder.SEEDS_METADATA, {}).items()}
            return recorder.RunInfo(
                config=config,
                seeds=seeds,
                mode=run["mode"],
                config_text=self.config_text(),
                software_version=run["software_version"],
                started_wall_ns=int(run["started_wall_ns"]),
                started_clock_ns=int(run["started_clock_ns"]),
            )
        except (KeyError, ValueError) as error:
            raise FlightLogError(f"{self.path} has no cfswarm run metadata ({error!r}): was it written by cfswarm?") from error

    def config_text(self) -> str | None:
        """The configuration file as it was loaded for the flight, when the recorder was given it."""
        for attachment in self._reader.iter_attachments():
            if attachment.name == recorder.CONFIG_ATTACHMENT:
                return attachment.data.decode()
        return None

    def recorder_stats(self) -> recorder.RecorderStats | None:
        """What the recorder counted at close; None in a recovered log (its writer never closed)."""
        stats = self.metadata().get(recorder.RECORDER_METADATA)
        if stats is None:
            return None
        return recorder.RecorderStats(
            written=int(stats["written"]),
            dropped=int(stats["dropped"]),
            errors=int(stats["errors"]),
            max_queue_depth=int(stats["max_queue_depth"]),
            last_error=stats["last_error"] or None,
        )
