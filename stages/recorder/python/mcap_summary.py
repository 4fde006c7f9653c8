"""A recording as the MCAP project's own Python reader sees it (the interoperability check of
issue 17): every channel with its encodings and message count, and, of each JSON channel, the
first message parsed. Prints one JSON object.

    python mcap_summary.py FILE.mcap
"""

import json
import sys

from mcap.reader import make_reader


def main(path):
    out = {"channels": {}, "first_json": {}, "statistics": None}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is not None and summary.statistics is not None:
            out["statistics"] = {
                "messages": summary.statistics.message_count,
                "channels": summary.statistics.channel_count,
                "chunks": summary.statistics.chunk_count,
            }
        for schema, channel, message in reader.iter_messages():
            c = out["channels"].setdefault(
                channel.topic,
                {
                    "message_encoding": channel.message_encoding,
                    "schema_name": schema.name if schema else "",
                    "schema_encoding": schema.encoding if schema else "",
                    "messages": 0,
                },
            )
            c["messages"] += 1
            if channel.message_encoding == "json" and channel.topic not in out["first_json"]:
                out["first_json"][channel.topic] = json.loads(message.data)
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1])
