#!/usr/bin/env python3
"""A Foxglove WebSocket client written here on the `websockets` package,
independent of the Rust server: it speaks the protocol (subprotocol
foxglove.sdk.v1), subscribes to topics, and decodes every message with the
protobuf schema the server advertised. Prints one JSON object for the Rust
tests (tests/live.rs).

    live_client.py URL --topics T1,T2 --seconds S [--wait-for TOPIC] [--stall S]

--wait-for: counting starts with the first message of TOPIC (the system up).
--stall: after subscribing, stop reading for this long first (a stalled
client), then read as usual.
Exit status 3 when a package is missing.
"""

import argparse
import asyncio
import base64
import json
import struct
import sys
import time

try:
    import websockets
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
except ImportError as e:
    print(f"live_client.py: a Python package is missing ({e})", file=sys.stderr)
    sys.exit(3)


def message_class(schema_name, schema_b64):
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    # Add files whose dependencies are in (Foxglove's schemas import each other).
    while pending:
        progressed = False
        for f in list(pending):
            try:
                pool.Add(f)
                pending.remove(f)
                progressed = True
            except Exception:  # noqa: BLE001 - a dependency comes later
                pass
        if not progressed:
            raise ValueError(f"{schema_name}: unresolvable descriptors")
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


async def run(args):
    topics = args.topics.split(",")
    deadline_connect = time.monotonic() + 30
    while True:
        try:
            ws = await websockets.connect(
                args.url, subprotocols=["foxglove.sdk.v1"], max_size=None
            )
            break
        except OSError:
            if time.monotonic() > deadline_connect:
                raise
            await asyncio.sleep(0.1)
    out = {"subprotocol": ws.subprotocol, "topics": {}, "advertised": {}}
    channels = {}
    subscribed = {}
    next_sub = 1
    counting = args.wait_for is None
    t_start = time.monotonic() if counting else None
    stalled = args.stall == 0

    give_up = time.monotonic() + args.seconds + args.stall + 30
    async with ws:
        while True:
            if t_start is not None and time.monotonic() - t_start >= args.seconds:
                break
            if time.monotonic() > give_up:
                out["error"] = f"nothing of {args.wait_for} within 30 s"
                break
            if not stalled and subscribed:
                # A stalled client: subscribed, then not reading at all.
                await asyncio.sleep(args.stall)
                stalled = True
                out["stalled_s"] = args.stall
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=1.0)
            except asyncio.TimeoutError:
                continue
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg.get("op") == "serverInfo":
                    out["server"] = msg.get("name")
                elif msg.get("op") == "advertise":
                    subs = []
                    for ch in msg["channels"]:
                        out["advertised"][ch["topic"]] = {
                            "encoding": ch["encoding"],
                            "schemaName": ch["schemaName"],
                            "schemaEncoding": ch.get("schemaEncoding"),
                        }
                        if ch["topic"] in topics and ch["topic"] not in [
                            c["topic"] for c in subscribed.values()
                        ]:
                            cls = message_class(ch["schemaName"], ch["schema"])
                            subscribed[next_sub] = {"topic": ch["topic"], "cls": cls}
                            subs.append({"id": next_sub, "channelId": ch["id"]})
                            next_sub += 1
                        channels[ch["id"]] = ch
                    if subs:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            if not raw or raw[0] != 0x01:
                continue
            sub_id, log_time = struct.unpack_from("<IQ", raw, 1)
            sub = subscribed.get(sub_id)
            if sub is None:
                continue
            topic = sub["topic"]
            entry = out["topics"].setdefault(
                topic, {"count": 0, "decode_errors": 0, "t_ns": [], "seqs": []}
            )
            try:
                m = sub["cls"].FromString(raw[13:])
            except Exception as e:  # noqa: BLE001 - reported to the test
                entry["decode_errors"] += 1
                entry["first_error"] = str(e)
                continue
            if not counting:
                if topic != args.wait_for:
                    continue
                counting = True
                t_start = time.monotonic()
            entry["count"] += 1
            entry["last_log_time"] = log_time
            if hasattr(m, "t_ns"):
                entry["t_ns"].append(m.t_ns)
                entry["seqs"].append(m.seq)
            if topic == "/tf":
                entry["frames"] = [t.child_frame_id for t in m.transforms]
            if topic == "/scene/forces":
                entry["arrows"] = len(m.entities[0].arrows) if m.entities else 0
            if topic == "/scene/arm":
                entry["entities"] = sorted(e.id for e in m.entities)
            if topic == "/log":
                entry.setdefault("names", [])
                if m.name not in entry["names"]:
                    entry["names"].append(m.name)
    out["seconds"] = args.seconds
    print(json.dumps(out))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("url")
    p.add_argument("--topics", required=True)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--wait-for")
    p.add_argument("--stall", type=float, default=0.0)
    asyncio.run(run(p.parse_args()))


if __name__ == "__main__":
    main()
