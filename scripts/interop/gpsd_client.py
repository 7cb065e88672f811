#!/usr/bin/python3
"""Reads skycompass's gpsd-protocol port with python3-gps (Debian's gps module), as a gpsd
client would: watch, read ATT objects, then ?POLL and ?DEVICES. Prints one JSON object per
line: {"kind": ..., ...}. Exits non-zero on a protocol error or a timeout.

Usage: gpsd_client.py HOST PORT COUNT
"""
import json
import sys
import time

import gps

host, port, count = sys.argv[1], sys.argv[2], int(sys.argv[3])
deadline = time.monotonic() + 30


def next_object(session):
    """The next JSON object the module unpacked (its `read` accepts only CRLF lines)."""
    while time.monotonic() < deadline:
        if session.waiting(1.0):
            if session.read() == -1:
                sys.exit("connection closed")
            if session.valid & gps.PACKET_SET:
                session.valid = 0
                return session.data
    sys.exit("timed out")


s = gps.gps(host=host, port=port, mode=gps.WATCH_ENABLE | gps.WATCH_JSON)
atts = 0
while atts < count:
    d = next_object(s)
    cls = d.get("class")
    if cls == "ATT":
        atts += 1
        print(json.dumps({"kind": "att", "heading": d.get("heading"), "time": d.get("time"),
                          "device": d.get("device"), "status": d.get("status")}))
    else:
        print(json.dumps({"kind": "other", "class": cls}))
s.stream(gps.WATCH_DISABLE)
s.send("?POLL;")
while True:
    d = next_object(s)
    if d.get("class") == "POLL":
        print(json.dumps({"kind": "poll", "active": d.get("active"), "att": len(d.get("att", []))}))
        break
s.send("?DEVICES;")
while True:
    d = next_object(s)
    if d.get("class") == "DEVICES":
        print(json.dumps({"kind": "devices", "paths": [x["path"] for x in d["devices"]]}))
        break
s.close()
