"""Reads an MCAP file with the Python `mcap` reader (PyPI) and prints what it
holds as one JSON object: per topic its schema name and encoding, message
encoding and count; whether the messages are in log-time order in the file;
and every message's fields that its JSON schema does not name (or the reverse).

Usage: python check_mcap.py FILE.mcap [TRUNCATED.mcap]

With a second file (a recording cut short, without its summary or footer),
also reads that one from its start, without seeking, up to where it breaks,
and reports how many messages it read and the error that stopped it.
"""

import json
import sys

from mcap.reader import NonSeekingReader, make_reader


def read_truncated(path):
    count = 0
    error = None
    with open(path, "rb") as f:
        try:
            for _schema, _channel, _message in NonSeekingReader(f, validate_crcs=True).iter_messages(log_time_order=False):
                count += 1
        except Exception as e:  # the cut: whatever the reader raises there
            error = f"{type(e).__name__}: {e}"
    return {"messages": count, "error": error}


def main(path, truncated=None):
    topics = {}
    problems = []
    last_log_time = -1
    in_order = True
    messages = 0
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            messages += 1
            t = topics.setdefault(
                channel.topic,
                {
                    "schema": schema.name if schema else None,
                    "schema_encoding": schema.encoding if schema else None,
                    "message_encoding": channel.message_encoding,
                    "count": 0,
                    "first_log_time": message.log_time,
                    "last_log_time": message.log_time,
                },
            )
            t["count"] += 1
            t["last_log_time"] = message.log_time
            if message.log_time < last_log_time:
                in_order = False
            last_log_time = message.log_time
            if schema is not None and schema.encoding == "jsonschema":
                properties = set(json.loads(schema.data)["properties"])
                fields = set(json.loads(message.data))
                if fields != properties:
                    problems.append(f"{channel.topic}: fields {sorted(fields ^ properties)} differ from the schema")
    print(
        json.dumps(
            {
                "topics": topics,
                "messages": messages,
                "in_log_time_order": in_order,
                "summary_message_count": summary.statistics.message_count if summary and summary.statistics else None,
                "problems": problems[:20],
                "truncated": read_truncated(truncated) if truncated else None,
            }
        )
    )


if __name__ == "__main__":
    main(*sys.argv[1:3])
