"""Salvage a flight log whose writer died (the Python `mcap` package has no `recover`).

A killed writer leaves a file with no summary and no footer, and possibly a half-written chunk at the end
(foxglove-sdk streams the open chunk with its length set to u64::MAX). Every complete record before that is
intact, so recovery streams the records in file order, re-registers schemas and channels, copies messages,
metadata and attachments into a new file, and lets the writer build a fresh index. The input is only read.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mcap.records import Attachment, Channel, DataEnd, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer

from cfswarm import __version__

RECOVERED_METADATA = "cfswarm.recovered"


class RecoveryError(RuntimeError):
    """Nothing could be recovered (not an MCAP file, or an output that would overwrite a file)."""


@dataclass(frozen=True)
class RecoveryReport:
    source: Path
    output: Path
    messages: int
    channels: int
    metadata: int
    attachments: int
    first_log_time_ns: int | None
    last_log_time_ns: int | None
    stopped_at: str  # "end of file" for a complete source, otherwise why reading stopped

    def summary(self) -> str:
        span = ""
        if self.first_log_time_ns is not None and self.last_log_time_ns is not None:
            span = f", {(self.last_log_time_ns - self.first_log_time_ns) / 1e9:.2f} s of log time"
        return (f"recovered {self.messages} messages on {self.channels} channels{span}, {self.metadata} metadata "
                f"records and {self.attachments} attachments from {self.source} into {self.output} "
                f"(reading stopped at: {self.stopped_at})")


def default_output(source: Path) -> Path:
    return source.with_name(f"{source.stem}.recovered{source.suffix or '.mcap'}")


def recover_log(source: str | Path, output: str | Path | None = None) -> RecoveryReport:
    source = Path(source)
    output = default_output(source) if output is None else Path(output)
    if not source.is_file():
        raise RecoveryError(f"{source}: no such file")
    if output.exists() or output.resolve() == source.resolve():
        raise RecoveryError(f"{output} exists; recovery never overwrites a file: pass --out with a new name")
    with source.open("rb") as stream:
        head = stream.read(8)
        if head != b"\x89MCAP0\r\n":
            raise RecoveryError(f"{source} is not an MCAP file (its first bytes are {head!r})")
        stream.seek(0)
        try:
            with output.open("xb") as sink:
                return _copy_records(source, output, stream, sink)
        except BaseException:
            output.unlink(missing_ok=True)  # a half-written output would look like a recovered log
            raise


def _copy_records(source: Path, output: Path, stream, sink) -> RecoveryReport:
    writer = Writer(sink, compression=CompressionType.ZSTD, index_types=IndexType.ALL)
    writer.start(profile="", library=f"cfswarm {__version__} recover")
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    messages = metadata = attachments = 0
    first = last = None
    stopped_at = "end of file"
    try:
        for record in StreamReader(stream, skip_magic=False).records:
            if isinstance(record, Schema) and record.id not in schema_ids:
                schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Channel) and record.id not in channel_ids:
                channel_ids[record.id] = writer.register_channel(
                    record.topic, record.message_encoding, schema_ids.get(record.schema_id, 0), record.metadata)
            elif isinstance(record, Message) and record.channel_id in channel_ids:
                writer.add_message(channel_ids[record.channel_id], record.log_time, record.data,
                                   record.publish_time, record.sequence)
                messages += 1
                first = record.log_time if first is None else min(first, record.log_time)
                last = record.log_time if last is None else max(last, record.log_time)
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, record.metadata)
                metadata += 1
            elif isinstance(record, Attachment):
                writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type, record.data)
                attachments += 1
            elif isinstance(record, DataEnd):
                break  # the summary section repeats what came before; the new writer writes its own
    except Exception as error:  # noqa: BLE001 - salvage stops at the first unreadable record, whatever broke it
        stopped_at = f"{type(error).__name__}: {error}" if str(error) else type(error).__name__
    writer.add_metadata(RECOVERED_METADATA, {"source": str(source), "stopped_at": stopped_at,
                                             "messages": str(messages)})
    writer.finish()
    return RecoveryReport(source, output, messages, len(channel_ids), metadata, attachments, first, last, stopped_at)
