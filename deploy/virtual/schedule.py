"""Faults scheduled in time for the `virtual-swarm` command: `T:INDEX:key=value,...` or `T:INDEX:reboot`."""

from __future__ import annotations

from dataclasses import dataclass, field

from cfswarm.deploy.virtual.faults import FaultConfig


@dataclass(frozen=True)
class ScheduledFault:
    at_s: float
    indexes: tuple[int, ...]
    changes: dict = field(default_factory=dict)  # FaultConfig fields to change
    reboot: bool = False


@dataclass
class FaultSchedule:
    events: list[ScheduledFault]

    @classmethod
    def parse(cls, items: list[str], count: int) -> "FaultSchedule":
        events = []
        for item in items:
            parts = item.split(":", 2)
            if len(parts) != 3:
                raise ValueError(f"--at {item!r}: expected T:INDEX:FAULTS, e.g. 10:0:outage=1")
            try:
                at_s = float(parts[0])
            except ValueError:
                raise ValueError(f"--at {item!r}: {parts[0]!r} is not a time in seconds") from None
            if parts[1] == "all":
                indexes = tuple(range(count))
            elif parts[1].isdigit() and int(parts[1]) < count:
                indexes = (int(parts[1]),)
            else:
                raise ValueError(f"--at {item!r}: index must be 'all' or 0..{count - 1}")
            if parts[2].strip() == "reboot":
                events.append(ScheduledFault(at_s, indexes, reboot=True))
            else:
                parsed = FaultConfig.parse(parts[2])
                changed = {k for k in parts[2].replace(" ", "").split(",") if k}
                keys = {c.partition("=")[0] for c in changed}
                events.append(ScheduledFault(at_s, indexes, {k: getattr(parsed, k) for k in keys}))
        return cls(sorted(events, key=lambda e: e.at_s))

    def apply_due(self, swarm, elapsed_s: float) -> None:
        while self.events and self.events[0].at_s <= elapsed_s:
            event = self.events.pop(0)
            for index in event.indexes:
                cf = swarm.crazyflies[index]
                if event.reboot:
                    cf.reboot()
                else:
                    cf.set_faults(cf.faults.replace(**event.changes))
