"""The ground station: the tick of ARCHITECTURE.md (loop.py), the flight phases, the safety layer,
command mapping, the live terminal view and the replayer."""
