#!/usr/bin/env python3
"""Read an MCAP file with the Python `mcap` package -- an implementation
independent of the Rust writer -- and print what it holds as one JSON object
for the Rust tests (tests/logger.rs) to check.

    python3 tests/mcap_check.py FILE.mcap [--seqs TOPIC]...

Reads the file twice: record by record from the start (StreamReader: what a
reader of a file cut short by a SIGKILL can recover; it stops at the first
incomplete record), and, when the file is complete, again through its
summary and index the way Foxglove does (SeekingReader). Every message is
validated against its channel's JSON Schema with the `jsonschema` package,
and every schema against the JSON Schema meta-schema.

Exit status 3 when a package is missing: the tests run it with their own
venv's Python (tests/common/venv.rs), which has tests/requirements.txt.
"""

import json
import sys

try:
    from mcap.exceptions import McapError
    from mcap.reader import SeekingReader
    from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
except ImportError as e:
    print(
        f"mcap_check.py: the Python package `mcap` is missing ({e}); "
        "run it with the tests' venv: target/test-venv/bin/python (tests/requirements.txt)",
        file=sys.stderr,
    )
    sys.exit(3)
try:
    import jsonschema
except ImportError as e:
    print(
        f"mcap_check.py: the Python package `jsonschema` is missing ({e}); "
        "run it with the tests' venv: target/test-venv/bin/python (tests/requirements.txt)",
        file=sys.stderr,
    )
    sys.exit(3)


def main(argv):
    path = argv[1]
    seq_topics = [argv[i + 1] for i, a in enumerate(argv) if a == "--seqs"]

    schemas = {}
    channels = {}
    out_channels = {}
    validators = {}
    schema_errors = []
    metadata = {}
    header = None
    footer = False
    error = None
    messages_read = 0
    gaps = []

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
            "invalid": 0,
            "first_invalid": None,
            "first_log_time": None,
            "last_log_time": None,
        }

    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Header):
                    header = {"profile": record.profile, "library": record.library}
                elif isinstance(record, Schema) and record.id not in schemas:
                    schemas[record.id] = record
                    if record.encoding == "jsonschema":
                        try:
                            schema = json.loads(record.data)
                            cls = jsonschema.validators.validator_for(schema)
                            cls.check_schema(schema)
                            validators[record.id] = cls(schema)
                        except Exception as e:  # noqa: BLE001 - reported to the test
                            schema_errors.append(f"{record.name}: {e}")
                elif isinstance(record, Channel):
                    channels[record.id] = record
                    # The summary section repeats schemas and channels.
                    if record.topic not in out_channels:
                        out_channels[record.topic] = channel_entry(record)
                elif isinstance(record, Metadata):
                    metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Message):
                    messages_read += 1
                    ch = channels[record.channel_id]
                    entry = out_channels[ch.topic]
                    entry["count"] += 1
                    if entry["first_log_time"] is None:
                        entry["first_log_time"] = record.log_time
                    entry["last_log_time"] = record.log_time
                    msg = json.loads(record.data)
                    if msg.get("t_ns") != record.log_time:
                        entry["log_time_mismatch"] += 1
                    if record.publish_time != record.log_time:
                        entry["publish_time_mismatch"] += 1
                    validator = validators.get(ch.schema_id)
                    if validator is None:
                        entry["invalid"] += 1
                    else:
                        err = next(iter(validator.iter_errors(msg)), None)
                        if err is not None:
                            entry["invalid"] += 1
                            if entry["first_invalid"] is None:
                                entry["first_invalid"] = f"{err.message} at {list(err.path)}"
                    if ch.topic in seq_topics:
                        entry.setdefault("seqs", []).append(msg["seq"])
                    if ch.topic == "/logger/gaps":
                        gaps.append(msg)
                    if ch.topic == "/servo/state" and "sample" not in entry:
                        entry["sample"] = msg
                elif isinstance(record, Footer):
                    footer = True
        except (McapError, EOFError, ValueError, OSError) as e:
            # A file cut short: everything before the incomplete record counts.
            error = f"{type(e).__name__}: {e}"

    indexed = None
    if footer and error is None:
        # The path Foxglove takes: summary, chunk indexes, message indexes.
        with open(path, "rb") as f:
            reader = SeekingReader(f, validate_crcs=True)
            summary = reader.get_summary()
            counts = {}
            for _schema, ch, _msg in reader.iter_messages(log_time_order=True):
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

    print(
        json.dumps(
            {
                "complete": footer and error is None,
                "error": error,
                "header": header,
                "metadata": metadata,
                "messages": messages_read,
                "channels": out_channels,
                "schema_errors": schema_errors,
                "gaps": gaps,
                "indexed": indexed,
            }
        )
    )


if __name__ == "__main__":
    main(sys.argv)
