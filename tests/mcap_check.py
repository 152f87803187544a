"""Reads a Petrel recording back with Python's `mcap` and
`mcap-protobuf-support`, independently of Petrel's Rust code: every channel
with a protobuf schema must decode every one of its messages as that
schema's type (from the FileDescriptorSet in the file, not from Petrel's
sources). Prints one JSON object: per topic the schema, the encoding, how
many messages there are and how many decoded, the drone ids in their
headers, and the summary's per-channel counts; exits 1 naming the first
message that does not decode.

    python tests/mcap_check.py FILE.mcap
"""

import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def main(path):
    factory = DecoderFactory()
    decoders = {}
    topics = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[factory])
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages():
            # A topic's messages that were not its key's type are on a
            # second channel without a schema: listed as "<topic> (raw)".
            key = channel.topic if schema is not None else channel.topic + " (raw)"
            t = topics.setdefault(
                key,
                {
                    "schema": schema.name if schema else "",
                    "encoding": channel.message_encoding,
                    "metadata": dict(channel.metadata),
                    "count": 0,
                    "decoded": 0,
                    "drones": [],
                    "types": [],
                },
            )
            t["count"] += 1
            if schema is None:
                continue
            if channel.id not in decoders:
                decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
            decode = decoders[channel.id]
            if decode is None:
                print(f"{channel.topic}: no decoder for {schema.name} ({channel.message_encoding})", file=sys.stderr)
                sys.exit(1)
            try:
                m = decode(message.data)
            except Exception as e:  # noqa: BLE001 - any failure is the finding
                print(f"{channel.topic} message {message.sequence}: does not decode as {schema.name}: {e}", file=sys.stderr)
                sys.exit(1)
            name = m.DESCRIPTOR.full_name
            if name != schema.name:
                print(f"{channel.topic}: decoded as {name}, schema says {schema.name}", file=sys.stderr)
                sys.exit(1)
            t["decoded"] += 1
            if name not in t["types"]:
                t["types"].append(name)
            if "header" in m.DESCRIPTOR.fields_by_name and m.HasField("header"):
                if m.header.drone_id not in t["drones"]:
                    t["drones"].append(m.header.drone_id)
    counts = {}
    if summary is not None and summary.statistics is not None:
        for cid, n in summary.statistics.channel_message_counts.items():
            ch = summary.channels[cid]
            key = ch.topic if ch.schema_id != 0 else ch.topic + " (raw)"
            counts[key] = counts.get(key, 0) + n
    print(json.dumps({"topics": topics, "summary_counts": counts}))


if __name__ == "__main__":
    main(sys.argv[1])
