"""The flight log: one MCAP file per flight, written without blocking the loop, read back by replay,
plot and Foxglove.

- `topics`: the topic catalogue (names, JSON schemas) and builders for Foxglove's typed messages.
- `recorder`: `Recorder.write(topic, t_ns, message)` on a writer thread with a bounded queue.
- `reader`: `FlightLog.open(path)`, messages decoded in log-time order, run metadata.
- `recover`: salvage a log whose writer died into a new indexed file.
- `playback`: play a log to a live Foxglove WebSocket on 127.0.0.1 at real-time speed.
- `plot`: the PNGs of `cfswarm plot`.
- `synthetic`: a synthetic flight through every topic, for tests and benchmarks of this package.
"""
