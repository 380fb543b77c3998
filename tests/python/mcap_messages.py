"""Reads a finished MCAP file with the official Python reader (by its summary and index) and
prints every message of the MSMR topics as JSON: the decoded payloads per topic, in log-time
order, and every metadata record by name. The end-to-end tests compare them with what the
robot and the operator sent."""

import json
import sys

from mcap.reader import make_reader


def main(path: str) -> None:
    topics = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            kind = channel.topic.rsplit("/", 1)[-1]
            if kind in ("state", "cmd", "event"):
                topics.setdefault(kind, []).append(
                    {"log_time": message.log_time, "data": json.loads(message.data)}
                )
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    print(json.dumps({"topics": topics, "metadata": metadata}))


if __name__ == "__main__":
    main(sys.argv[1])
