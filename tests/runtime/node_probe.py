"""Probe run in its own process (ZENOH_RUNTIME is read once per process): while a request
handler is busy, do the node's subscribers still get samples, and does the reply arrive?

Prints one JSON line: received during the handler, total sent, the reply.
"""

from __future__ import annotations

import json
import sys
import threading
import time

import zenoh
from vcmrig.runtime.keys import Keys
from vcmrig.runtime.messages import CODEC, Empty, Reply, ok
from vcmrig.runtime.node import Node


def peer(listen: list[str], connect: list[str]) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    return zenoh.open(conf)


def main(port: int) -> None:
    endpoint = f"tcp/127.0.0.1:{port}"
    with peer([endpoint], []) as a, peer([], [endpoint]) as b:
        node = Node(a, Keys("probe"), "rig", 10.0)
        got: list[float] = []
        a.declare_subscriber("probe/data", lambda s: got.append(time.monotonic()))
        in_handler = threading.Event()
        span: dict[str, float] = {}

        def slow(_req: Empty) -> Reply:
            span["t0"] = time.monotonic()
            in_handler.set()
            time.sleep(0.6)
            span["t1"] = time.monotonic()
            return ok("slow", "done")

        node.serve("probe/slow", Empty, slow)
        pub = b.declare_publisher("probe/data")
        deadline = time.monotonic() + 10
        # the subscriber and the queryable are known to b once a first sample goes through
        while not got and time.monotonic() < deadline:
            pub.put(b"x")
            time.sleep(0.01)
        replies: list[Reply] = []

        def ask() -> None:
            for r in b.get("probe/slow", timeout=5.0):
                if r.ok is not None:
                    replies.append(CODEC.decode(r.ok.payload.to_bytes(), Reply))

        asker = threading.Thread(target=ask)
        t_ask = time.monotonic()
        asker.start()
        in_handler.wait(5.0)
        sent = 0
        while "t1" not in span and time.monotonic() < deadline:
            pub.put(b"x")
            sent += 1
            time.sleep(0.005)
        asker.join(10.0)
        t_reply = time.monotonic() - t_ask
        during = sum(1 for t in got if span.get("t0", 0.0) < t < span.get("t1", 0.0))
        node.close()
        print(
            json.dumps(
                {
                    "during": during,
                    "sent": sent,
                    "reply_ok": bool(replies and replies[0].ok),
                    "replies": len(replies),
                    "reply_s": t_reply,
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    main(int(sys.argv[1]))
