"""The telemetry worker process: `Telemetry`'s records from stdin into a `RerunWriter`.

    python -m gcs.station.telemetry_worker

(started by `gcs.station.telemetry.Telemetry`, not by hand)

Protocol: length-prefixed pickles on stdin (`encode_record`), JSON lines on stdout.
The first record is the writer's configuration; the worker answers `{"url": ...}` once
the sink is open, or `{"error": ...}` and exits 2. Then `("f", TelemetryFrame)`,
`("e", t_s, text, level)`, and `("close",)` or end of input, after which it sends what
it holds, flushes the sink and answers `{"frames_logged": n, "dropped": n,
"last_error": ...}`. SIGINT is ignored: the station decides when the recording ends.
"""

from __future__ import annotations

import json
import signal
import sys
import time

from gcs.station.rerun_writer import RerunWriter
from gcs.station.telemetry import RecordReader, TelemetryError

MAX_BATCH_FRAMES = 2000


def _reply(obj: dict) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


def main() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    reader = RecordReader(sys.stdin.buffer.fileno())
    records: list = []
    while not records and not reader.eof:
        records = reader.read(None)
    if not records:
        return 2
    config = dict(records.pop(0))
    batch_s = float(config.pop("batch_s"))
    try:
        writer = RerunWriter(**config)
    except TelemetryError as exc:
        _reply({"error": str(exc)})
        return 2
    except Exception as exc:  # rerun's own errors, worded as they come
        _reply({"error": f"cannot open telemetry sink {config.get('sink')!r}: {exc}"})
        return 2
    _reply({"url": writer.url})
    batch: list = []
    deadline = time.monotonic() + batch_s
    closing = False
    while True:
        for item in records:
            kind = item[0]
            if kind == "f":
                batch.append(item[1])
            elif kind == "e":
                writer.send(batch)  # events stay in order with the frames around them
                batch = []
                writer.event(*item[1:])
            elif kind == "close":
                closing = True
        if closing or reader.eof:
            break
        if len(batch) >= MAX_BATCH_FRAMES or time.monotonic() >= deadline:
            writer.send(batch)
            batch = []
            deadline = time.monotonic() + batch_s
        records = reader.read(max(0.0, deadline - time.monotonic()))
    writer.send(batch)
    try:
        writer.close()
    except Exception as exc:
        writer.last_error = repr(exc)
    _reply(
        {
            "frames_logged": writer.frames_logged,
            "dropped": writer.dropped,
            "last_error": writer.last_error,
        }
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
