"""An independent reader of the monitor's MCAP files (the `mcap` package
from PyPI, as Foxglove's own tooling reads them), for the tests.

    python3 read_mcap.py FILE [TOPIC:FIELD ...]

prints one JSON object: messages per topic, the schema name and encoding
of each channel, the values of each TOPIC:FIELD in order (the message's
JSON), the summary's message count when the file has one, and the error
that ended a cut-off file (null for a complete one).
"""

import json
import sys

from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.records import Channel, Message, Schema


def main():
    path, wanted = sys.argv[1], sys.argv[2:]
    counts, channels, schemas, fields = {}, {}, {}, {w: [] for w in wanted}
    error = None
    with open(path, "rb") as f:
        try:
            # Linear, record by record: a cut-off file is read up to its
            # last complete record (chunk).
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    schema = schemas.get(record.schema_id)
                    channels[record.id] = {
                        "topic": record.topic,
                        "message_encoding": record.message_encoding,
                        "schema": schema.name if schema else None,
                        "schema_encoding": schema.encoding if schema else None,
                    }
                elif isinstance(record, Message):
                    topic = channels[record.channel_id]["topic"]
                    counts[topic] = counts.get(topic, 0) + 1
                    data = None
                    for w in wanted:
                        t, field = w.split(":", 1)
                        if t == topic:
                            data = data or json.loads(record.data)
                            fields[w].append(data[field])
        except Exception as e:  # the end of a cut-off file
            error = f"{type(e).__name__}: {e}"
    summary_count = None
    if error is None:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
            if summary is not None and summary.statistics is not None:
                summary_count = summary.statistics.message_count
    print(json.dumps({
        "counts": counts,
        "channels": list(channels.values()),
        "fields": fields,
        "summary_message_count": summary_count,
        "error": error,
    }))


if __name__ == "__main__":
    main()
