#!/usr/bin/env python3
"""A client of the Foxglove WebSocket protocol (foxglove.websocket.v1), written from the
protocol's specification (github.com/foxglove/ws-protocol, docs/spec.md) with the `websockets`
package: connects, reads serverInfo and the advertised channels, subscribes to the topics
given, and decodes what arrives: JSON messages as JSON, foxglove.CompressedImage (protobuf:
field 2 the image bytes, field 3 the format) down to the pixels of its PNG.

The client offers the subprotocols of FOXGLOVE_SUBPROTOCOLS (comma-separated; default
"foxglove.websocket.v1,foxglove.sdk.v1": the Foxglove SDK's servers name the same protocol
foxglove.sdk.v1) and prints the one the server chose.

Usage: foxglove_client.py ws://HOST:PORT TIMEOUT_S TOPIC... — prints one JSON object: the
server's name, the channels, and per topic the messages decoded (at most 3 each). Exits once
every topic has a message (a JSON one with "status": "valid" for JSON topics) or at the
timeout.
"""

import asyncio
import json
import os
import struct
import sys
import zlib

import websockets


def varint(buf, i):
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if b < 0x80:
            return value, i


def protobuf_fields(buf):
    """Field number -> list of raw values (bytes for length-delimited fields)."""
    out = {}
    i = 0
    while i < len(buf):
        key, i = varint(buf, i)
        field, wire = key >> 3, key & 7
        if wire == 0:
            value, i = varint(buf, i)
        elif wire == 1:
            value = buf[i:i + 8]
            i += 8
        elif wire == 2:
            n, i = varint(buf, i)
            value = bytes(buf[i:i + n])
            i += n
        elif wire == 5:
            value = buf[i:i + 4]
            i += 4
        else:
            raise ValueError(f"protobuf wire type {wire}")
        out.setdefault(field, []).append(value)
    return out


def decode_png(data):
    """Width, height, colour type and the number of distinct bytes of the decoded rows."""
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("not a PNG")
    i, idat, ihdr = 8, b"", None
    while i < len(data):
        (n,) = struct.unpack(">I", data[i:i + 4])
        kind = data[i + 4:i + 8]
        body = data[i + 8:i + 8 + n]
        if zlib.crc32(kind + body) != struct.unpack(">I", data[i + 8 + n:i + 12 + n])[0]:
            raise ValueError(f"PNG chunk {kind!r}: bad CRC")
        if kind == b"IHDR":
            ihdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        i += 12 + n
    width, height, depth, colour = ihdr[0], ihdr[1], ihdr[2], ihdr[3]
    channels = {0: 1, 2: 3, 4: 2, 6: 4}[colour]
    raw = zlib.decompress(idat)
    row = 1 + width * channels * depth // 8
    if len(raw) != row * height:
        raise ValueError(f"PNG data is {len(raw)} bytes, {row * height} expected")
    return {"width": width, "height": height, "colour_type": colour, "depth": depth,
            "distinct_bytes": len(set(raw))}


async def main(url, timeout, topics):
    result = {"channels": [], "messages": {t: [] for t in topics}}
    offered = os.environ.get("FOXGLOVE_SUBPROTOCOLS",
                             "foxglove.websocket.v1,foxglove.sdk.v1").split(",")
    try:
        ws_cm = websockets.connect(url, subprotocols=offered, max_size=64 * 1024 * 1024,
                                   open_timeout=timeout)
        ws = await ws_cm.__aenter__()
    except websockets.exceptions.InvalidStatus as e:
        print(json.dumps({"refused": e.response.status_code, "offered": offered}))
        return
    async with ws:
        result["subprotocol"] = ws.subprotocol
        by_sub = {}
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout

        def done():
            for t in topics:
                msgs = result["messages"][t]
                if not msgs:
                    return False
                if "json" in msgs[-1] and msgs[-1]["json"].get("status") != "valid":
                    return False
            return True

        while not done():
            left = deadline - loop.time()
            if left <= 0:
                break
            try:
                msg = await asyncio.wait_for(ws.recv(), left)
            except asyncio.TimeoutError:
                break
            if isinstance(msg, str):
                m = json.loads(msg)
                if m["op"] == "serverInfo":
                    result["server"] = m["name"]
                elif m["op"] == "advertise":
                    subs = []
                    for ch in m["channels"]:
                        result["channels"].append({k: ch.get(k) for k in
                                                   ("id", "topic", "encoding", "schemaName",
                                                    "schemaEncoding")})
                        if ch["topic"] in topics:
                            sub = len(by_sub) + 1
                            by_sub[sub] = ch
                            subs.append({"id": sub, "channelId": ch["id"]})
                    if subs:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            if msg[0] != 0x01:
                continue
            sub, log_time = struct.unpack("<IQ", msg[1:13])
            ch = by_sub[sub]
            payload = msg[13:]
            entry = {"log_time_ns": log_time, "bytes": len(payload)}
            if ch["encoding"] == "json":
                entry["json"] = json.loads(payload)
            elif ch["schemaName"] == "foxglove.CompressedImage":
                f = protobuf_fields(payload)
                entry["format"] = f[3][0].decode()
                entry["frame_id"] = f.get(4, [b""])[0].decode()
                entry["image"] = decode_png(f[2][0])
            out = result["messages"][ch["topic"]]
            if len(out) < 3:
                out.append(entry)
            else:
                out[-1] = entry
    print(json.dumps(result))


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1], float(sys.argv[2]), sys.argv[3:]))
