"""An independent reader of our recordings: PyPI `mcap` with
`mcap-protobuf-support`, which builds message classes from the schema (the
descriptor set) embedded in the file. Prints {topic: [count, schema name,
the first message's non-bytes fields]} as JSON.

usage: read_mcap.py FILE
"""

import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def main():
    out = {}
    with open(sys.argv[1], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            entry = out.setdefault(channel.topic, [0, schema.name, None])
            entry[0] += 1
            if entry[2] is None:
                entry[2] = {f.name: v for f, v in decoded.ListFields() if not isinstance(v, bytes)}
    print(json.dumps(out, default=str))


if __name__ == "__main__":
    main()
