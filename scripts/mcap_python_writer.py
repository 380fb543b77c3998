#!/usr/bin/env python3
"""The official Python `mcap` writer writing given messages, timed: the other side of
`cargo bench -p msmr-tests --bench mcap_writers`.

Usage: mcap_python_writer.py MESSAGES.jsonl OUT.mcap SCHEMA.json
Reads one JSON message per line (all read before the clock starts), writes each on the
`/robot/{id}/state` topic with the `msmr.RobotState` JSON Schema, zstd chunks of 256 KiB, as
the server's recorder does, and prints `python_mcap_seconds=<s> messages=<n>`.
"""

import sys
import time

from mcap.writer import CompressionType, Writer


def main() -> None:
    messages_path, out_path, schema_path = sys.argv[1:4]
    with open(messages_path, "rb") as f:
        messages = [line.rstrip(b"\n") for line in f if line.strip()]
    with open(schema_path, "rb") as f:
        schema = f.read()
    stamps = [int(1_765_700_000_000_000_000 + i * 20_000_000) for i in range(len(messages))]
    with open(out_path, "wb") as out:
        started = time.perf_counter()
        writer = Writer(out, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        writer.start(profile="", library="python mcap")
        schema_id = writer.register_schema(name="msmr.RobotState", encoding="jsonschema", data=schema)
        channel_id = writer.register_channel(
            topic="/robot/bench-1/state", message_encoding="json", schema_id=schema_id
        )
        for seq, (message, stamp) in enumerate(zip(messages, stamps)):
            writer.add_message(
                channel_id=channel_id, log_time=stamp, publish_time=stamp, data=message, sequence=seq
            )
        writer.finish()
        elapsed = time.perf_counter() - started
    print(f"python_mcap_seconds={elapsed:.6f} messages={len(messages)}")


if __name__ == "__main__":
    main()
