#!/usr/bin/env python3
"""Read an MCAP file with the Python `mcap` package and decode every message
with `mcap-protobuf-support` from the schema the file carries --
implementations independent of the Rust writer -- and print what it holds as
one JSON object for the Rust tests (tests/logger.rs, tests/hand_device.rs)
to check: per channel its counts, its first message ("sample") and its last.

    python3 tests/mcap_check.py FILE.mcap [--seqs TOPIC]... [--messages TOPIC]...

--seqs lists a channel's seqs, --messages every decoded message of it.

Damage -- a failed CRC, data that does not decompress or parse, a message
its schema does not decode, a complete file (trailing magic) that does not
read to its end -- makes it exit 4 naming the first one, so no test can
forget to look. A file merely cut short (a SIGKILLed writer: the last record
incomplete, no trailing magic) is not damage: "complete" is false and
"error" says where it stopped. --report-damage instead lists the damage in
"damage" and exits 0, for tests that make damage on purpose.

Reads the file twice: record by record from the start (StreamReader: what a
reader of a file cut short by a SIGKILL can recover; it stops at the first
incomplete record), and, when the file is complete, again through its
summary and index the way Foxglove does (SeekingReader). CRCs are checked.

Exit status 3 when a package is missing: the tests run it with their own
venv's Python (tests/common/venv.rs), which has tests/requirements.txt.
"""

import json
import struct
import sys

try:
    from mcap.exceptions import EndOfFile, McapError
    from mcap.reader import SeekingReader
    from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    from mcap_protobuf.decoder import DecoderFactory
except ImportError as e:
    print(
        f"mcap_check.py: a Python package is missing ({e}); "
        "run it with the tests' venv: target/test-venv/bin/python (tests/requirements.txt)",
        file=sys.stderr,
    )
    sys.exit(3)


def finite(v):
    """JSON has no NaN or infinity: those become their names."""
    if isinstance(v, float) and v != v or v in (float("inf"), float("-inf")):
        return str(v)
    return v


def to_py(msg):
    """A protobuf message as plain Python: every field, enums as numbers."""
    out = {}
    for f in msg.DESCRIPTOR.fields:
        v = getattr(msg, f.name)
        repeated = getattr(f, "is_repeated", None)
        if repeated is None:
            repeated = f.label == f.LABEL_REPEATED
        if f.type == f.TYPE_MESSAGE:
            out[f.name] = [to_py(x) for x in v] if repeated else to_py(v)
        else:
            out[f.name] = [finite(x) for x in v] if repeated else finite(v)
    return out


def main(argv):
    path = argv[1]
    seq_topics = [argv[i + 1] for i, a in enumerate(argv) if a == "--seqs"]
    message_topics = [argv[i + 1] for i, a in enumerate(argv) if a == "--messages"]
    report_damage = "--report-damage" in argv
    damage = []

    schemas = {}
    channels = {}
    out_channels = {}
    decoders = {}
    metadata = {}
    header = None
    footer = False
    error = None
    messages_read = 0
    gaps = []
    factory = DecoderFactory()

    def channel_entry(ch):
        s = schemas.get(ch.schema_id)
        return {
            "channel_id": ch.id,
            "schema_id": ch.schema_id,
            "schema_name": s.name if s else None,
            "schema_encoding": s.encoding if s else None,
            "message_encoding": ch.message_encoding,
            "metadata": dict(ch.metadata),
            "count": 0,
            "log_time_mismatch": 0,
            "publish_time_mismatch": 0,
            "undecodable": 0,
            "first_error": None,
            "first_log_time": None,
            "last_log_time": None,
            # Messages whose log time is before the previous one's of the
            # channel, in file order (a reader playing the file back jumps).
            "log_time_backwards": 0,
        }

    offset = None
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Header):
                    header = {"profile": record.profile, "library": record.library}
                elif isinstance(record, Schema) and record.id not in schemas:
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                    # The summary section repeats schemas and channels.
                    if record.topic not in out_channels:
                        out_channels[record.topic] = channel_entry(record)
                elif isinstance(record, Metadata):
                    metadata[record.name] = dict(record.metadata)
                    if record.name == "mbfc":
                        offset = int(record.metadata["realtime_minus_monotonic_ns"])
                elif isinstance(record, Message):
                    messages_read += 1
                    ch = channels[record.channel_id]
                    entry = out_channels[ch.topic]
                    entry["count"] += 1
                    if entry["first_log_time"] is None:
                        entry["first_log_time"] = record.log_time
                    elif record.log_time < entry["last_log_time"]:
                        entry["log_time_backwards"] += 1
                    entry["last_log_time"] = record.log_time
                    if record.publish_time != record.log_time:
                        entry["publish_time_mismatch"] += 1
                    schema = schemas.get(ch.schema_id)
                    try:
                        decode = decoders.get(ch.id)
                        if decode is None:
                            decode = factory.decoder_for(ch.message_encoding, schema)
                            decoders[ch.id] = decode
                        msg = to_py(decode(record.data))
                    except Exception as e:  # noqa: BLE001 - reported to the test
                        entry["undecodable"] += 1
                        if entry["first_error"] is None:
                            entry["first_error"] = f"{type(e).__name__}: {e}"
                        continue
                    if "t_ns" in msg and offset is not None:
                        if msg["t_ns"] + offset != record.log_time:
                            entry["log_time_mismatch"] += 1
                    if ch.topic in seq_topics:
                        entry.setdefault("seqs", []).append(msg["seq"])
                    if ch.topic in message_topics:
                        entry.setdefault("messages", []).append(msg)
                    if ch.topic == "/logger/gaps":
                        gaps.append(msg)
                    if "sample" not in entry:
                        entry["sample"] = msg
                    entry["last"] = msg
                elif isinstance(record, Footer):
                    footer = True
        except (EndOfFile, EOFError, struct.error) as e:
            # A file cut short: everything before the incomplete record counts.
            error = f"{type(e).__name__}: {e}"
        except Exception as e:  # noqa: BLE001 - a CRC, zstd or parse failure is damage
            error = f"{type(e).__name__}: {e}"
            damage.append(error)
    if error is not None and not damage:
        # A writer killed mid-record leaves no trailing magic; a file that has
        # it and still stops short was damaged after it was finished.
        with open(path, "rb") as f:
            f.seek(0, 2)
            if f.tell() >= 8:
                f.seek(-8, 2)
                if f.read(8) == b"\x89MCAP0\r\n":
                    damage.append(f"a finished file that does not read to its end: {error}")

    indexed = None
    if footer and error is None:
        # The path Foxglove takes: summary, chunk indexes, message indexes.
        try:
            with open(path, "rb") as f:
                reader = SeekingReader(f, validate_crcs=True, decoder_factories=[factory])
                summary = reader.get_summary()
                counts = {}
                for _schema, ch, _msg, _decoded in reader.iter_decoded_messages(
                    log_time_order=True
                ):
                    counts[ch.topic] = counts.get(ch.topic, 0) + 1
                stats = summary.statistics if summary else None
                indexed = {
                    "counts": counts,
                    "chunk_indexes": len(summary.chunk_indexes) if summary else 0,
                    "statistics_counts": {
                        channels[cid].topic: n
                        for cid, n in (stats.channel_message_counts.items() if stats else [])
                    },
                }
        except Exception as e:  # noqa: BLE001 - the summary or an index is damaged
            damage.append(f"indexed read: {type(e).__name__}: {e}")

    for topic, entry in out_channels.items():
        if entry["undecodable"]:
            damage.append(
                f"{topic}: {entry['undecodable']} undecodable messages, the first: "
                f"{entry['first_error']}"
            )
    if damage and not report_damage:
        print(f"mcap_check.py: {path} is damaged: {damage[0]}", file=sys.stderr)
        sys.exit(4)

    print(
        json.dumps(
            {
                "complete": footer and error is None,
                "error": error,
                "header": header,
                "metadata": metadata,
                "messages": messages_read,
                "channels": out_channels,
                "gaps": gaps,
                "indexed": indexed,
                "damage": damage,
            },
            default=str,
        )
    )


if __name__ == "__main__":
    main(sys.argv)
