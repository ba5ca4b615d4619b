"""Reading a lisan-run MCAP log record by record, so that a truncated file gives what it holds.

The reader walks the file linearly (CRCs checked), decompresses each chunk, and stops at the first
incomplete record: a log whose writer was killed yields every complete chunk and `complete=False`. A
file cut anywhere after its magic bytes is a truncated MCAP file, not an unreadable one: it yields what
it holds (perhaps only the header, metadata and netlist attachment, if it was cut inside its first
chunk; perhaps nothing), and `recovered()` says what that is.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

from lisan_deploy.errors import LisanError, shorten

MAGIC = b"\x89MCAP0\r\n"
PROFILE = "lisan-run"


@dataclass
class RunLog:
    path: Path
    size: int
    profile: str = ""
    library: str = ""
    complete: bool = False
    problem: str | None = None
    schemas: dict = field(default_factory=dict)      # id -> (name, encoding, data)
    channels: dict = field(default_factory=dict)     # id -> (topic, message_encoding, schema_id)
    messages: dict = field(default_factory=dict)     # topic -> [(log_time, decoded JSON)]
    attachments: dict = field(default_factory=dict)  # name -> (media_type, bytes)
    metadata: dict = field(default_factory=dict)     # name -> dict
    compression: set = field(default_factory=set)
    chunks: int = 0
    header: bool = False  # the header record was read

    @property
    def is_lisan(self) -> bool:
        """Written by lisan-run (its profile, or its metadata in a copy made by another tool)."""
        return self.profile == PROFILE or PROFILE in self.metadata

    def recovered(self) -> str:
        """What a truncated file still holds, in words: 'header, metadata lisan-run, ..., 0 messages'."""
        parts = ["header"] if self.header else []
        parts += [f"metadata {name}" for name in self.metadata]
        parts += [f"attachment {name}" for name in self.attachments]
        n = sum(len(m) for m in self.messages.values())
        parts.append(f"{n} messages in {self.chunks} complete chunks" if n else "no messages")
        return ", ".join(parts) if self.header else "nothing (cut inside the header)"

    def truncated_note(self) -> str:
        """One line for a report on a truncated log ('' if complete)."""
        if self.complete:
            return ""
        return f"{self.path} is TRUNCATED (no footer: its writer was killed); recovered {self.recovered()}"

    def topic(self, name: str) -> list[dict]:
        return [m for _, m in self.messages.get(name, [])]

    @property
    def run_metadata(self) -> dict:
        return self.metadata.get("lisan-run", {})

    def require_lisan(self) -> None:
        """A one-line error unless this is a lisan-run log holding steps to report on."""
        if not self.complete and not self.channels and (self.is_lisan or not self.metadata):
            # cut inside its first chunk (schemas and channels travel in it): nothing to report on
            # What is known: where the file ends. Not when or why its writer stopped (a chunk fills after
            # 256 KiB of messages, which is seconds or minutes of a run depending on the actor and the task).
            raise LisanError(f"{self.path}: TRUNCATED inside its first chunk (the file ends after {self.size} bytes, "
                             f"before its first chunk of messages is complete, and has no footer); "
                             f"recovered {self.recovered()}")
        if "lisan-run" not in self.metadata or "/step" not in {c[0] for c in self.channels.values()}:
            raise LisanError(f"{self.path}: an MCAP file, but not a lisan-run log "
                             "(no lisan-run metadata or /step channel)")

    def netlist_document(self) -> tuple[bytes, dict]:
        if "netlist.json" not in self.attachments:
            raise LisanError(f"{self.path}: the log has no netlist attachment"
                             + (" (the file is truncated)" if not self.complete else ""))
        raw = self.attachments["netlist.json"][1]
        try:
            doc = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise LisanError(f"{self.path}: the netlist attachment is not JSON") from None
        if not isinstance(doc, dict):
            raise LisanError(f"{self.path}: the netlist attachment is not a JSON object")
        return raw, doc

    def checked_netlist(self) -> tuple[dict, str]:
        """The attached netlist document and its content hash, checked against itself and the metadata."""
        from lisan_deploy.netlist import content_hash

        _, doc = self.netlist_document()
        actual = content_hash(doc)
        if doc.get("content_hash") != actual:
            raise LisanError(f"{self.path}: the netlist attachment's content hash does not match its content")
        claimed = self.run_metadata.get("netlist_content_hash")
        if claimed != actual:
            raise LisanError(f"{self.path}: the log's metadata names netlist {claimed}, but the attachment is {actual}")
        return doc, actual


def read_run_log(path: str | Path, progress=None) -> RunLog:
    """The log at `path`, read to its end or to its first incomplete record; `progress(offset)` is called
    with the file offset reached after each chunk."""
    from mcap.exceptions import McapError
    from mcap.reader import breakup_chunk
    from mcap.records import Attachment, Channel, Chunk, Footer, Header, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    path = Path(path)
    if not path.is_file():
        raise LisanError(f"log not found: {path}")
    size = path.stat().st_size
    if size == 0:
        raise LisanError(f"{path}: empty file")
    with open(path, "rb") as f:
        magic = f.read(len(MAGIC))
        if magic != MAGIC:
            if size < len(MAGIC) and MAGIC.startswith(magic):  # cut inside the magic itself
                return RunLog(path, size, problem="EndOfFile: cut inside the magic bytes")
            raise LisanError(f"{path}: not an MCAP file (bad magic)")
        f.seek(0)
        log = RunLog(path, size)

        def handle(rec) -> None:
            if isinstance(rec, Schema):
                log.schemas[rec.id] = (rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel):
                log.channels[rec.id] = (rec.topic, rec.message_encoding, rec.schema_id)
            elif isinstance(rec, Message):
                topic, encoding, _ = log.channels[rec.channel_id]
                data = rec.data
                if encoding == "json":
                    try:
                        data = json.loads(rec.data)
                    except ValueError:  # UnicodeDecodeError included
                        if log.profile == PROFILE:
                            raise  # a lisan-run log's messages are JSON: the file is damaged from here
                        data = bytes(rec.data)  # another program's: kept as it is
                log.messages.setdefault(topic, []).append((rec.log_time, data))
            elif isinstance(rec, Attachment):
                log.attachments[rec.name] = (rec.media_type, rec.data)
            elif isinstance(rec, Metadata):
                log.metadata[rec.name] = dict(rec.metadata)

        try:
            for rec in StreamReader(f, emit_chunks=True, validate_crcs=True).records:
                if isinstance(rec, Header):
                    log.profile, log.library, log.header = rec.profile, rec.library, True
                elif isinstance(rec, Chunk):
                    log.chunks += 1
                    log.compression.add(rec.compression or "none")
                    for inner in breakup_chunk(rec, validate_crc=True):
                        handle(inner)
                    if progress is not None:
                        progress(f.tell())
                elif isinstance(rec, Footer):
                    log.complete = True
                else:
                    handle(rec)
        except (McapError, EOFError, struct.error, ValueError, KeyError) as exc:
            log.problem = f"{type(exc).__name__}: {shorten(str(exc))}".rstrip(": ")
    return log
