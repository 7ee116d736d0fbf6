"""An independent client of the Foxglove WebSocket protocol, written from its
specification with PyPI `websockets` and `protobuf` (not the Foxglove SDK).

The protocol's v1 (subprotocol `foxglove.sdk.v1`, formerly
`foxglove.websocket.v1`): JSON text frames `serverInfo`, `advertise`,
`unadvertise`, `status` from the server and `subscribe`, `unsubscribe` from
the client; binary frames from the server, opcode 1 `MessageData`:
u8 opcode, u32 LE subscription id, u64 LE timestamp ns, payload.

usage:
  foxglove_client.py subscribe URL SUBPROTOCOL SECONDS TOPIC [TOPIC...]
      connects offering only SUBPROTOCOL, waits (up to 30 s) until every
      TOPIC is advertised, subscribes to them, receives for SECONDS, decodes
      every message with the schema the server advertised, prints one JSON
      report.
  foxglove_client.py garbage URL
      sends malformed and unexpected messages; prints one JSON report.
"""

import asyncio
import base64
import json
import struct
import sys
import time

import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.asyncio.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"
ADVERTISE_TIMEOUT_S = 30.0


def message_class(schema_b64, schema_name):
    """The message class of `schema_name` from an advertised FileDescriptorSet."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    pending = {f.name: f for f in fds.file}
    added = set()

    def add(name):
        if name in added:
            return
        f = pending[name]
        for dep in f.dependency:
            add(dep)
        pool.Add(f)
        added.add(name)

    for name in list(pending):
        add(name)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def describe(msg):
    """A few fields of a decoded message, for the report."""
    out = {}
    fields = msg.DESCRIPTOR.fields_by_name
    for field in ("h_air_mm", "sequence", "model_id", "acquisition_time_ns", "state",
                  "width", "height", "step", "encoding"):
        if field in fields:
            out[field] = getattr(msg, field)
    if "data" in fields:
        out["data_len"] = len(msg.data)
        out["data_max"] = max(msg.data) if msg.data else 0
    return out


async def subscribe(url, subprotocol, seconds, topics):
    report = {"statuses": [], "topics": {}}
    async with connect(url, subprotocols=[subprotocol], max_size=None) as ws:
        report["subprotocol"] = ws.subprotocol
        channels = {}
        deadline = time.monotonic() + ADVERTISE_TIMEOUT_S
        while not all(t in {c["topic"] for c in channels.values()} for t in topics):
            left = deadline - time.monotonic()
            if left <= 0:
                report["error"] = "advertise timeout"
                break
            try:
                frame = await asyncio.wait_for(ws.recv(), left)
            except asyncio.TimeoutError:
                continue
            if isinstance(frame, bytes):
                continue
            m = json.loads(frame)
            if m.get("op") == "serverInfo":
                report["server_name"] = m.get("name")
            elif m.get("op") == "advertise":
                for c in m["channels"]:
                    channels[c["id"]] = c
            elif m.get("op") == "unadvertise":
                for i in m["channelIds"]:
                    channels.pop(i, None)
            elif m.get("op") == "status":
                report["statuses"].append(m)
        report["advertised"] = len(channels)
        report["advertised_topics"] = sorted(c["topic"] for c in channels.values())
        report["not_protobuf"] = sorted(
            c["topic"]
            for c in channels.values()
            if c.get("encoding") != "protobuf" or c.get("schemaEncoding") != "protobuf"
        )
        by_topic = {c["topic"]: c for c in channels.values()}
        subs = {}
        for i, t in enumerate(topics):
            c = by_topic.get(t)
            if c is None:
                continue
            subs[i] = {
                "topic": t,
                "schema_name": c["schemaName"],
                "cls": message_class(c["schema"], c["schemaName"]),
                "rx": [],
                "stamps": [],
                "undecodable": 0,
                "first": None,
                "last": None,
            }
        await ws.send(json.dumps({
            "op": "subscribe",
            "subscriptions": [{"id": i, "channelId": by_topic[s["topic"]]["id"]} for i, s in subs.items()],
        }))
        report["subscribed_at"] = time.time()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                frame = await asyncio.wait_for(ws.recv(), end - time.monotonic())
            except asyncio.TimeoutError:
                break
            now = time.time()
            if isinstance(frame, str):
                m = json.loads(frame)
                if m.get("op") == "status":
                    report["statuses"].append(m)
                continue
            if len(frame) < 13 or frame[0] != 1:
                continue
            sub_id, stamp = struct.unpack_from("<IQ", frame, 1)
            s = subs.get(sub_id)
            if s is None:
                continue
            try:
                msg = s["cls"].FromString(frame[13:])
            except Exception:
                s["undecodable"] += 1
                continue
            s["rx"].append(now)
            s["stamps"].append(stamp)
            s["last"] = describe(msg)
            if s["first"] is None:
                s["first"] = s["last"]
        report["unsubscribed_at"] = time.time()
    for s in subs.values():
        rx = s["rx"]
        span = rx[-1] - rx[0] if len(rx) > 1 else 0.0
        stamps = s["stamps"]
        report["topics"][s["topic"]] = {
            "schema_name": s["schema_name"],
            "count": len(rx),
            "undecodable": s["undecodable"],
            "first_rx": rx[0] if rx else None,
            "last_rx": rx[-1] if rx else None,
            "rate_hz": (len(rx) - 1) / span if span > 0 else 0.0,
            "stamp_rate_hz": (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e9)
            if len(stamps) > 1 and stamps[-1] > stamps[0]
            else 0.0,
            "stamps_ordered": all(a <= b for a, b in zip(stamps, stamps[1:])),
            "first": s["first"],
            "last": s["last"],
        }
    return report


async def garbage(url):
    report = {"statuses": [], "closed_by_server": False}
    junk_text = [
        "not json at all",
        "{}",
        json.dumps({"op": "nonsense"}),
        json.dumps({"op": "subscribe"}),
        json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 999999999}]}),
        json.dumps({"op": "subscribe", "subscriptions": [{"id": -1, "channelId": "x"}]}),
        json.dumps({"op": "unsubscribe", "subscriptionIds": [12345]}),
        json.dumps({"op": "advertise", "channels": [{"id": 1, "topic": "x", "encoding": "json"}]}),
        "[" * 10000,
    ]
    junk_binary = [b"", b"\x00", b"\x01", b"\x01" + b"\xff" * 64, b"\x02\x00", bytes(range(256)) * 16]
    try:
        async with connect(url, subprotocols=[SUBPROTOCOL], max_size=None) as ws:
            report["subprotocol"] = ws.subprotocol
            for t in junk_text:
                await ws.send(t)
            for b in junk_binary:
                await ws.send(b)
            end = time.monotonic() + 2.0
            while time.monotonic() < end:
                try:
                    frame = await asyncio.wait_for(ws.recv(), end - time.monotonic())
                except asyncio.TimeoutError:
                    break
                if isinstance(frame, str):
                    m = json.loads(frame)
                    if m.get("op") == "status":
                        report["statuses"].append(m.get("message"))
    except websockets.exceptions.ConnectionClosed:
        report["closed_by_server"] = True
    return report


def main():
    mode = sys.argv[1]
    if mode == "subscribe":
        url, subprotocol, seconds = sys.argv[2], sys.argv[3], float(sys.argv[4])
        report = asyncio.run(subscribe(url, subprotocol, seconds, sys.argv[5:]))
    elif mode == "garbage":
        report = asyncio.run(garbage(sys.argv[2]))
    else:
        sys.exit(f"unknown mode {mode!r}")
    print(json.dumps(report), flush=True)
    sys.exit(1 if "error" in report else 0)


if __name__ == "__main__":
    main()
