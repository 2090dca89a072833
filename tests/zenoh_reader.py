"""An independent reader of the bridges' Zenoh traffic.

It uses the eclipse-zenoh Python package (not our code) and decodes every
message from the tables of docs/wire.md alone (not from our structs): if the
documentation and the bridge disagree, this fails.

    python zenoh_reader.py WIRE_MD ENDPOINT KEY_PREFIX COUNT TIMEOUT_S

Prints one JSON object per decoded message: key, type name, sender, epoch,
and the fields by name.
"""

import json
import re
import struct
import sys
import time

import zenoh

KINDS = {"u8": ("B", 1), "u16": ("H", 2), "u32": ("I", 4), "u64": ("Q", 8), "f64": ("d", 8)}


def tables(path):
    """{type name: (payload bytes, [(offset, size, kind, count, field)])}"""
    out = {}
    name = None
    for line in open(path, encoding="utf-8"):
        m = re.match(r"### `([^`]+)` \((\d+) bytes\)", line)
        if m:
            name = m.group(1)
            out[name] = (int(m.group(2)), [])
            continue
        m = re.match(r"\| (\d+) \| (\d+) \| (\w+)(?:\[(\d+)\])? \| (\w+) \|", line)
        if m and name:
            offset, size, kind, count, field = m.groups()
            out[name][1].append((int(offset), int(size), kind, int(count or 1), field))
    return out


def decode(payload, known):
    if payload[:4] != b"MBFC":
        raise ValueError("not an envelope")
    version, length, sender, epoch, n = struct.unpack_from("<HHQIB", payload, 4)
    if version != 1:
        raise ValueError(f"envelope version {version}")
    type_name = payload[21 : 21 + n].decode("ascii")
    body = payload[21 + n :]
    if len(body) != length:
        raise ValueError(f"{type_name}: {len(body)} bytes, header says {length}")
    size, fields = known[type_name]
    if length != size:
        raise ValueError(f"{type_name}: {length} bytes, the table says {size}")
    values = {}
    for offset, fsize, kind, count, field in fields:
        code, width = KINDS[kind]
        assert width * count == fsize, field
        v = struct.unpack_from("<" + code * count, body, offset)
        values[field] = v[0] if count == 1 else list(v)
    return {"type": type_name, "sender": sender, "epoch": epoch, "fields": values}


def main():
    wire_md, endpoint, prefix, count, timeout = sys.argv[1:6]
    known = tables(wire_md)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    received = []
    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(f"{prefix}/slave/*", zenoh.handlers.FifoChannel(4096))
        deadline = time.time() + float(timeout)
        while len(received) < int(count) and time.time() < deadline:
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.001)
                continue
            msg = decode(bytes(sample.payload.to_bytes()), known)
            msg["key"] = str(sample.key_expr)
            received.append(msg)
    for m in received:
        print(json.dumps(m))


if __name__ == "__main__":
    main()
