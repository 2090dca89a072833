"""A process that is not the master trying to command the robot through the
link between sites, with a client we did not write (eclipse-zenoh) and the
encoding of docs/wire.md alone (not our structs).

    python zenoh_stranger.py publish WIRE_MD ENDPOINT PREFIX SECONDS
    python zenoh_stranger.py peer WIRE_MD ENDPOINT PREFIX SECONDS FORGE_AT_S FORGE_COUNT

publish: open a session to ENDPOINT and, as a master of its own (its own
sender id and stream), send motion commands 5 cm off the robot's position
claiming E_in = 1e6 J, at 1 kHz for SECONDS, sequence numbers from 1e12.

peer: be the master site's bridge itself (the authenticated peer, the only
master): hold the robot where it is with motion commands at 1 kHz for
SECONDS, E_in rising slowly as a master at rest's would, and FORGE_AT_S
after the servo is first seen enabled, claim E_in = 1e6 J in FORGE_COUNT
consecutive commands: a forged energy claim the bridge cannot tell from an
honest one.

Prints one JSON object: whether the session opened (and why not), what was
sent, what was seen.
"""

import json
import os
import struct
import sys
import time

import zenoh

from zenoh_reader import KINDS, decode, tables

FORGED_SEQ0 = 10**12
FORGED_E_IN = 1e6


def encode(known, type_name, fields, sender, epoch):
    size, layout = known[type_name]
    body = bytearray(size)
    for offset, fsize, kind, count, field in layout:
        code, _ = KINDS[kind]
        value = fields.get(field, [0] * count if count > 1 else 0)
        values = value if count > 1 else [value]
        struct.pack_into("<" + code * count, body, offset, *values)
    name = type_name.encode("ascii")
    head = b"MBFC" + struct.pack("<HHQIB", 1, size, sender, epoch, len(name))
    return head + name + bytes(body)


def force_command_name(known):
    names = [n for n in known if n.startswith("mbfc::ForceCommand.")]
    assert len(names) == 1, names
    return names[0]


def open_session(endpoint):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("connect/timeout_ms", "2000")
    conf.insert_json5("connect/exit_on_failure", "true")
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def paced(seconds):
    """Yield about once a millisecond for `seconds`."""
    start = time.monotonic()
    k = 0
    while time.monotonic() - start < seconds:
        yield k
        k += 1
        wait = start + k * 1e-3 - time.monotonic()
        if wait > 0:
            time.sleep(wait)


def publish(known, session, prefix, seconds):
    name = force_command_name(known)
    sender = int.from_bytes(os.urandom(8), "little") | 1
    stream = int.from_bytes(os.urandom(8), "little") | 1
    states = session.declare_subscriber(f"{prefix}/slave/servo_state", zenoh.handlers.FifoChannel(4096))
    pub = session.declare_publisher(f"{prefix}/master/force_command")
    x = None
    seen = published = 0
    for k in paced(seconds):
        while (sample := states.try_recv()) is not None:
            seen += 1
            x = decode(bytes(sample.payload.to_bytes()), known)["fields"]["x"]
        target = [(x or [0.25, 0.4, 0.0])[0] + 0.05, (x or [0.25, 0.4, 0.0])[1], 0.0]
        fields = {
            "seq": FORGED_SEQ0 + k,
            "t_ns": time.monotonic_ns(),
            "stream": stream,
            "task_dim": 2,
            "kind": 1,
            "x_master": target,
            "e_in": FORGED_E_IN,
        }
        pub.put(encode(known, name, fields, sender, 0))
        published += 1
    return {"sender": sender, "published": published, "states_seen": seen, "first_seq": FORGED_SEQ0}


def peer(known, session, prefix, seconds, forge_at_s, forge_count):
    name = force_command_name(known)
    sender = int.from_bytes(os.urandom(8), "little") | 1
    stream = int.from_bytes(os.urandom(8), "little") | 1
    states = session.declare_subscriber(f"{prefix}/slave/servo_state", zenoh.handlers.FifoChannel(4096))
    pub = session.declare_publisher(f"{prefix}/master/force_command")
    hold = state_seq = enabled_at = None
    sent = forged = seen = 0
    e_in = 0.0
    for k in paced(seconds):
        while (sample := states.try_recv()) is not None:
            seen += 1
            f = decode(bytes(sample.payload.to_bytes()), known)["fields"]
            state_seq = f["seq"]
            hold = hold or f["x"]
            if f["mode"] == 1 and enabled_at is None:
                enabled_at = time.monotonic()
        if hold is None:
            continue
        # A master at rest puts in next to nothing: 1 µJ a cycle.
        e_in += 1e-6
        claim = e_in
        if (
            enabled_at is not None
            and time.monotonic() - enabled_at >= forge_at_s
            and forged < forge_count
        ):
            claim = FORGED_E_IN
            forged += 1
        fields = {
            "seq": k + 1,
            "t_ns": time.monotonic_ns(),
            "stream": stream,
            "state_seq": state_seq,
            "task_dim": 2,
            "kind": 1,
            "x_master": hold,
            "e_in": claim,
        }
        pub.put(encode(known, name, fields, sender, 0))
        sent += 1
    return {"sender": sender, "sent": sent, "forged": forged, "states_seen": seen}


def main():
    mode, wire_md, endpoint, prefix, seconds = sys.argv[1:6]
    known = tables(wire_md)
    try:
        session = open_session(endpoint)
    except Exception as e:  # the refusal is the result, whatever its type
        print(json.dumps({"opened": False, "error": f"{type(e).__name__}: {e}"}))
        return
    with session:
        if mode == "publish":
            out = publish(known, session, prefix, float(seconds))
        else:
            out = peer(known, session, prefix, float(seconds), float(sys.argv[6]), int(sys.argv[7]))
    out["opened"] = True
    print(json.dumps(out))


if __name__ == "__main__":
    main()
