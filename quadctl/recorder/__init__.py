"""The MCAP flight log: a writer process fed by a pipe, and a reader that survives crashes.

What a log holds (every message decodes with the stock decoders of its encoding):

* ``/tick``: one message a control tick, ROS 2 CDR (schema ``quadctl/msg/Tick``, ros2msg),
  nested per part: ``timing``, ``state``, ``reference``, ``errors``, ``observer``,
  ``wrench``, ``motors`` (``TICK_LAYOUT``). ``read_log`` splits it back into those topics.
* ``/tf``: ``foxglove.FrameTransform`` (JSON) world → base_link and world → reference at
  50 Hz, for Foxglove's 3D panel; ``/log``: every event as ``foxglove.Log``, for its Log
  panel; ``/events`` and ``/link``: the daemon's own JSON records.

Why a separate process: closing a zstd chunk (11–22 ms) must never delay a control tick,
and in a thread it would still hold the GIL. The daemon packs each tick with one
``struct.pack`` into its CDR message and hands it over a non-blocking pipe in batches;
the writer adds it to the file as it is. A full pipe drops whole frames (counted), never
blocks. When the daemon dies, even by SIGKILL, the writer sees end-of-file and finishes
the file with its index; if the writer itself is killed, chunks of ~0.4 s bound the
loss, and ``read_log`` falls back to a streaming read of everything before the cut.
Logs of earlier versions (one JSON channel per part) read as before.

By job: ``layout`` (the tick's record, its CDR encoding and schema, the frames on the
pipe), ``channels`` (the channels a log has, the same in the live view), ``writer`` (the
daemon's non-blocking handle on the writer process), ``process`` (the writer process,
``python -m quadctl.recorder write OUT.mcap``), ``reader`` (``read_log``, whole or cut).
Reading a log is this package's public face: ``from quadctl.recorder import read_log``.

Imports ``quadctl.core``, ``quadctl.settings`` and ``quadctl.recorder`` only.
"""

from quadctl.recorder.reader import FlightLog, read_log

__all__ = ["FlightLog", "read_log"]
