"""Reads an MCAP file with the official Python reader (independent of the Rust writer) and
prints a JSON summary: channels with their encodings and schema names, message counts per
topic, whether every message decodes as JSON, and the first and last state message."""

import json
import sys

from mcap.reader import make_reader


def main(path: str) -> None:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        channels = {}
        for ch in summary.channels.values():
            schema = summary.schemas[ch.schema_id]
            json.loads(schema.data)  # the schema must itself be JSON
            channels[ch.topic] = {
                "message_encoding": ch.message_encoding,
                "schema_name": schema.name,
                "schema_encoding": schema.encoding,
            }
        counts = {}
        first_state = last_state = None
        log_times_ordered = True
        previous = 0
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            data = json.loads(message.data)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic.endswith("/state"):
                first_state = first_state or data
                last_state = data
            if message.log_time < previous:
                log_times_ordered = False
            previous = message.log_time
        print(json.dumps({
            "channels": channels,
            "counts": counts,
            "chunked": summary.chunk_indexes != [],
            "compression": sorted({c.compression for c in summary.chunk_indexes}),
            "metadata": [m.name for m in reader.iter_metadata()],
            "log_times_ordered": log_times_ordered,
            "first_state": first_state,
            "last_state": last_state,
        }))


if __name__ == "__main__":
    main(sys.argv[1])
