"""Reads an MCAP file that may still be being recorded (no summary, no footer) with the
official Python reader's stream reader, from the start, and prints a JSON summary: channels with
their schema names, message counts per topic, how many states decode as JSON, whether log times
are ordered, and whether the bytes end exactly at a record boundary (a download of a recording
must never end inside a record)."""

import json
import os
import sys

from mcap.exceptions import EndOfFile
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader


def main(path: str) -> None:
    size = os.path.getsize(path)
    schemas = {}
    channels = {}
    counts = {}
    states_decoded = 0
    log_times_ordered = True
    previous = 0
    footer = False
    with open(path, "rb") as f:
        last_end = f.tell()
        try:
            for record in StreamReader(f).records:
                # Records inside a chunk come out after the whole chunk was read.
                last_end = f.tell()
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    topic = channels[record.channel_id].topic
                    counts[topic] = counts.get(topic, 0) + 1
                    if topic.endswith("/state"):
                        json.loads(record.data)
                        states_decoded += 1
                    if record.log_time < previous:
                        log_times_ordered = False
                    previous = record.log_time
            footer = True
        except EndOfFile:
            pass
    print(json.dumps({
        "channels": {
            ch.topic: {
                "schema_name": schemas[ch.schema_id].name,
                "schema_encoding": schemas[ch.schema_id].encoding,
                "message_encoding": ch.message_encoding,
            }
            for ch in channels.values()
        },
        "counts": counts,
        "states_decoded": states_decoded,
        "log_times_ordered": log_times_ordered,
        "footer": footer,
        "ends_at_record_boundary": footer or last_end == size,
        "bytes": size,
    }))


if __name__ == "__main__":
    main(sys.argv[1])
