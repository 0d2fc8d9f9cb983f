"""Run recordings: every `swarm/**` message of a run in one MCAP file (`run.mcap`), and reading it back.

Format (the choice and why)
---------------------------
- One MCAP channel per key expression (topic = the key, e.g. `swarm/3/layer2`), created on the key's
  first message; channel metadata `{"kind": <message kind>, "schema_version": "1"}`.
- Messages are the **wire bytes as published**: msgpack maps of `comms/codec.py`, message encoding
  `msgpack` (in the MCAP registry of well-known encodings), no schema record (msgpack is
  self-describing; the schemas are `comms/messages.py`, named by the channel's `kind`).
- Liveliness tokens (`swarm/<id>/alive`) are recorded too, as channels of kind `presence`, message
  encoding `json`, data `{"alive": true|false}`: when an agent appears and when it dies.
- `log_time` and `publish_time` are the recorder's wall clock at receipt (ns since the Unix epoch);
  `sequence` counts messages per channel.
- The launcher writes one metadata record named `run` (scenario, seed, planner, drone radius, ...).
- Chunks are zstd-compressed (the mcap package's default).

Why not json + jsonschema (what Foxglove reads)? Replay must be faithful: verbatim bytes replay
byte for byte, including the float32/float64 dtype of every array and messages a test made invalid
on purpose, while a JSON re-encoding must decode, base64 every array and rebuild the msgpack on
replay. Re-encoding also costs the recorder a decode and a JSON dump per message during the run
(a 1500-point scan: 18 KB of msgpack, ~25 KB of base64 JSON), and Foxglove could still not draw our
`{dtype, shape, data}` arrays as point clouds without a conversion to its own schemas. Visual tools
are served by converting a recording offline (or by a viewer subscribing to the keys), not by
making the run pay for it.

This module needs only mcap and msgpack (no zenoh): `launch/plot.py` reads recordings with it.
The Zenoh side (a subscriber on `swarm/**` feeding `RecordingWriter`) is `comms/recorder.py`, the
player is `comms/replay.py`.
"""

from __future__ import annotations

import json
import struct
import threading
import time
from collections import Counter
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from mcap.exceptions import EndOfFile
from mcap.records import Channel, Footer, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from comms import codec, keys
from comms.messages import SCHEMA_VERSION

MESSAGE_ENCODING = "msgpack"
PRESENCE_KIND = "presence"
PRESENCE_ENCODING = "json"
UNKNOWN_KIND = "unknown"  # a swarm/** key the contract does not know: recorded all the same
RUN_METADATA = "run"
PROFILE = ""  # no MCAP profile: this is not a ROS recording
LIBRARY = "pcswarm-recorder"
# Bytes per MCAP chunk (the mcap package's default): what a crash can lose, and a zstd call's size.
CHUNK_SIZE = 1024 * 1024


class RecordingError(ValueError):
    """A recording is missing, not MCAP, corrupt or truncated; the text names the file and the problem."""


# A run's recording, in its run folder (launch/swarm.py writes it unless --no-record).
RECORDING_NAME = "run.mcap"


def find_recording(run: str | Path) -> Path:
    """RUN/run.mcap for a run folder, else the file itself; RecordingError when there is none."""
    run = Path(run)
    if run.is_dir():
        path = run / RECORDING_NAME
        if not path.is_file():
            raise RecordingError(
                f"{run} holds no {RECORDING_NAME} (launch/swarm.py records a run unless --no-record)"
            )
        return path
    if not run.exists():
        raise RecordingError(f"{run}: no such run folder or recording")
    return run


def kind_of(key: str) -> str:
    """The message kind recorded for a key (`unknown` for keys outside the contract)."""
    try:
        return keys.kind_for_key(key)
    except keys.KeyFormatError:
        return UNKNOWN_KIND


def key_class(key: str, kind: str) -> str:
    """A coarse class of a key, to count messages by: scan, layer, traj, clock, poses, event,
    obstacles, result, kill (launcher notices), presence, unknown."""
    if key == keys.LAUNCH_KILLS:
        return "kill"
    return kind


class RecordingWriter:
    """Writes a recording, one message at a time, from any thread (a lock serialises the writer).

    `add(key, data)` for a message as it travelled, `presence(key, alive)` for a liveliness change.
    `close()` writes the MCAP summary (counts, indexes); a file left without it (a crash) can still be
    read up to its last complete chunk with `read_recording(..., allow_truncated=True)`.
    """

    def __init__(
        self, path: str | Path, metadata: Mapping[str, Any] | None = None, chunk_size: int = CHUNK_SIZE
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO = open(self.path, "wb")  # closed in close()
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._lock = threading.Lock()
        self._channels: dict[str, int] = {}
        self._sequence: Counter[int] = Counter()
        self.counts: Counter[str] = Counter()  # messages per key
        self._kinds: dict[str, str] = {}
        self.bytes_in = 0  # payload bytes before compression
        self._closed = False
        if metadata:
            self.add_metadata(RUN_METADATA, metadata)

    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """A metadata record; values that are not strings are stored as JSON."""
        as_str = {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in data.items()}
        with self._lock:
            if not self._closed:
                self._writer.add_metadata(name, as_str)

    def _channel(self, key: str, kind: str, encoding: str) -> int:
        cid = self._channels.get(key)
        if cid is None:
            meta = {"kind": kind, "schema_version": str(SCHEMA_VERSION)}
            cid = self._writer.register_channel(
                topic=key,
                message_encoding=encoding,
                metadata=meta,
                schema_id=0,  # 0: no schema
            )
            self._channels[key] = cid
        return cid

    def _write(self, key: str, kind: str, encoding: str, data: bytes, t_ns: int | None) -> None:
        t_ns = time.time_ns() if t_ns is None else t_ns
        with self._lock:
            if self._closed:
                return  # a late sample after close: the recording is already finished
            cid = self._channel(key, kind, encoding)
            seq = self._sequence[cid]
            self._sequence[cid] = seq + 1
            self._writer.add_message(
                channel_id=cid, log_time=t_ns, data=data, publish_time=t_ns, sequence=seq
            )
            self.counts[key] += 1
            self._kinds[key] = kind
            self.bytes_in += len(data)

    def add(self, key: str, data: bytes, t_ns: int | None = None) -> None:
        """Record one message's bytes as they travelled on `key` (not decoded, not validated)."""
        self._write(key, kind_of(key), MESSAGE_ENCODING, bytes(data), t_ns)

    def presence(self, key: str, alive: bool, t_ns: int | None = None) -> None:
        """Record a liveliness token appearing (alive) or vanishing on `key`."""
        data = json.dumps({"alive": bool(alive)}).encode()
        self._write(key, PRESENCE_KIND, PRESENCE_ENCODING, data, t_ns)

    def counts_by_class(self) -> dict[str, int]:
        with self._lock:
            out: Counter[str] = Counter()
            for key, n in self.counts.items():
                out[key_class(key, self._kinds[key])] += n
        return dict(sorted(out.items()))

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            self._file.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- reading -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RecordedMessage:
    key: str
    kind: str  # message kind, `presence` or `unknown`
    log_time_ns: int
    data: bytes

    def decode(self) -> dict[str, Any]:
        """The decoded, validated message (codec.MessageError if it was invalid on the wire too)."""
        if self.kind == PRESENCE_KIND:
            return json.loads(self.data)
        return codec.decode(self.kind, self.data)


@dataclass
class Recording:
    """A whole recording in memory: messages in file order (the order they were received)."""

    path: Path
    messages: list[RecordedMessage]
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = True  # False when the file ended before its footer (a crashed recorder)

    def counts_by_class(self) -> dict[str, int]:
        out = Counter(key_class(m.key, m.kind) for m in self.messages)
        return dict(sorted(out.items()))

    def of_kind(self, kind: str, key: str | None = None) -> Iterator[tuple[RecordedMessage, dict[str, Any]]]:
        """(record, decoded message) for every message of `kind` (on `key` only, if given); messages
        that fail to decode are skipped, as a live subscriber would drop them."""
        for m in self.messages:
            if m.kind == kind and (key is None or m.key == key):
                try:
                    yield m, m.decode()
                except (codec.MessageError, ValueError):
                    continue

    def against_result(self, result: dict[str, Any]) -> dict[str, tuple[int, int]]:
        """{what: (recorded, the result file's count)} for every figure both hold
        (docs/recordings.md): the scans, the world's other messages, each agent's traj + layer messages."""
        by_class = self.counts_by_class()
        m = result["measurements"]["messages"]
        out = {
            "scan": (by_class.get("scan", 0), m["scans_published"]),
            "world (clock, poses, event, obstacles)": (
                sum(by_class.get(k, 0) for k in ("clock", "poses", "event", "obstacles")),
                m["world"]["sent"] - m["scans_published"],
            ),
        }
        sent = Counter(keys.parse_agent_id(m.key) for m in self.messages if m.kind in ("traj", "layer"))
        for agent, stats in result["measurements"]["agents"].items():
            out[f"agent {agent} (traj, layers)"] = (sent[int(agent)], stats["messages"]["sent"])
        return out

    def run_info(self) -> dict[str, Any]:
        """The launcher's `run` metadata with JSON values parsed back ({} if there is none)."""
        out: dict[str, Any] = {}
        for k, v in self.metadata.get(RUN_METADATA, {}).items():
            try:
                out[k] = json.loads(v)
            except ValueError:
                out[k] = v
        return out


MAGIC = b"\x89MCAP0\r\n"  # opens and closes every complete MCAP file


def check_recording(path: str | Path, allow_truncated: bool = False) -> bool:
    """Cheap checks before reading a recording (its first and last bytes); True if it is complete.

    RecordingError for a missing file, a file that is not MCAP, or (unless `allow_truncated`) a file
    that does not end with the closing magic: its writer died before `close()`.
    """
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such recording (expected an MCAP file, e.g. RUN/run.mcap)")
    with open(path, "rb") as f:
        head = f.read(len(MAGIC))
        if head != MAGIC:
            raise RecordingError(
                f"{path}: not an MCAP file (it starts with {head[:8]!r}, not the MCAP magic)"
            )
        f.seek(0, 2)
        size = f.tell()
        f.seek(max(0, size - len(MAGIC)))
        complete = size >= 2 * len(MAGIC) and f.read() == MAGIC
    if not complete and not allow_truncated:
        raise RecordingError(
            f"{path}: truncated MCAP recording (no closing footer: the recorder stopped before finishing"
            " the file; pass allow_truncated / --allow-truncated to read what is there)"
        )
    return complete


def iter_messages(
    path: str | Path,
    kinds: set[str] | frozenset[str] | None = None,
    allow_truncated: bool = False,
    metadata: dict[str, dict[str, str]] | None = None,
) -> Iterator[RecordedMessage]:
    """Stream a recording's messages in file order (the order they were received), only those of
    `kinds` if given; metadata records found on the way are put into `metadata`. RecordingError
    naming the file and the problem for anything unreadable."""
    path = Path(path)
    check_recording(path, allow_truncated)
    channels: dict[int, Channel] = {}
    n = 0
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True, record_size_limit=1 << 30).records:
                if isinstance(record, Channel):
                    if record.message_encoding not in (MESSAGE_ENCODING, PRESENCE_ENCODING):
                        raise RecordingError(
                            f"{path}: not a swarm recording: channel {record.topic!r} has message "
                            f"encoding {record.message_encoding!r} (want {MESSAGE_ENCODING!r})"
                        )
                    channels[record.id] = record
                elif isinstance(record, Message):
                    ch = channels.get(record.channel_id)
                    if ch is None:
                        raise RecordingError(
                            f"{path}: corrupt MCAP: a message on channel {record.channel_id}, never declared"
                        )
                    n += 1
                    kind = ch.metadata.get("kind") or kind_of(ch.topic)
                    if kinds is None or kind in kinds:
                        yield RecordedMessage(ch.topic, kind, record.log_time, bytes(record.data))
                elif isinstance(record, Metadata) and metadata is not None:
                    metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Footer):
                    return
        except RecordingError:
            raise
        except Exception as e:
            # McapError: bad CRC, bad opcode, ...; EndOfFile / struct errors: the file stops inside a
            # record (a writer that died before closing it); zstd or msgpack errors from damaged chunks.
            truncated = isinstance(e, EndOfFile | EOFError | struct.error)
            if truncated and allow_truncated:
                return
            what = "truncated" if truncated else "corrupt"
            raise RecordingError(
                f"{path}: {what} MCAP recording after {n} messages ({type(e).__name__}: {e})"
            ) from None


def read_recording(
    path: str | Path, kinds: set[str] | frozenset[str] | None = None, allow_truncated: bool = False
) -> Recording:
    """A whole recording (only the messages of `kinds`, if given) in memory; see `iter_messages`."""
    complete = check_recording(path, allow_truncated)
    metadata: dict[str, dict[str, str]] = {}
    messages = list(iter_messages(path, kinds, allow_truncated, metadata))
    return Recording(Path(path), messages, metadata, complete)


def main(argv: list[str] | None = None) -> int:
    """`python -m comms.recording FILE`: message counts per key class and per key, as JSON."""
    import argparse
    import sys

    parser = argparse.ArgumentParser(prog="python -m comms.recording", description=main.__doc__)
    parser.add_argument("recording")
    parser.add_argument("--allow-truncated", action="store_true", help="read a file a crash left unfinished")
    args = parser.parse_args(argv)
    per_key: Counter[str] = Counter()
    bytes_per_key: Counter[str] = Counter()
    kinds: dict[str, str] = {}
    first = last = None
    metadata: dict[str, dict[str, str]] = {}
    try:
        complete = check_recording(args.recording, args.allow_truncated)
        # Streamed, not held: a long run's scans would not fit in memory.
        for m in iter_messages(args.recording, None, args.allow_truncated, metadata):
            per_key[m.key] += 1
            bytes_per_key[m.key] += len(m.data)
            kinds[m.key] = m.kind
            first = m.log_time_ns if first is None else first
            last = m.log_time_ns
    except RecordingError as e:
        print(f"recording: {e}", file=sys.stderr)
        return 2
    by_class: Counter[str] = Counter()
    bytes_by_class: Counter[str] = Counter()
    for key, n in per_key.items():
        by_class[key_class(key, kinds[key])] += n
        bytes_by_class[key_class(key, kinds[key])] += bytes_per_key[key]
    run = Recording(Path(args.recording), [], metadata, complete).run_info()
    doc = {
        "path": args.recording,
        "complete": complete,
        "messages": sum(per_key.values()),
        "bytes": Path(args.recording).stat().st_size,
        "wall_span_s": 0.0 if first is None else (last - first) / 1e9,
        "by_class": dict(sorted(by_class.items())),
        "payload_bytes_by_class": dict(sorted(bytes_by_class.items())),  # before compression
        "by_key": dict(sorted(per_key.items())),
        "run": run,
    }
    print(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
