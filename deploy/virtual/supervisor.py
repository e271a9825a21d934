"""Supervisor, port 9: arming, crash recovery, emergency stop and its keep-alive watchdog, the state
bitfield, and the commander watchdogs (docs/crtp.md §4.2, §5, §6; F supervisor.c, crtp_supervisor.c).
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass

INFO_CHANNEL, COMMAND_CHANNEL = 0, 1
CMD_ARM, CMD_CRASH_RECOVERY, CMD_EMERGENCY_STOP, CMD_EMERGENCY_STOP_WATCHDOG = 1, 2, 3, 4
INFO_BITFIELD = 0x0C
REPLY_FLAG = 0x80

SETPOINT_LEVEL_OUT_S = 0.5  # COMMANDER_WDT_TIMEOUT_STABILIZE
SETPOINT_SHUTDOWN_S = 2.0  # COMMANDER_WDT_TIMEOUT_SHUTDOWN
EMERGENCY_STOP_WATCHDOG_S = 1.0  # DEFAULT_EMERGENCY_STOP_WATCHDOG_TIMEOUT
# Flying lasts this long after the last step with a motor above idle thrust (IS_FLYING_HYSTERESIS_THRESHOLD), so a
# touchdown is reported 2 s after the motors went idle, not when the vehicle comes to rest (docs/lab-path.md §11).
IS_FLYING_HYSTERESIS_S = 2.0
TUMBLE_RIGHTING_S = 2.0  # a tumbled vehicle lying still for this long is upright again (picked up)


class Bit(enum.IntEnum):
    CAN_BE_ARMED = 0
    ARMED = 1
    AUTO_ARM = 2
    CAN_FLY = 3
    FLYING = 4
    TUMBLED = 5
    LOCKED = 6
    CRASHED = 7
    HL_ACTIVE = 8
    HL_TRAJECTORY_FINISHED = 9
    HL_DISABLED = 10


class WatchdogStage(enum.IntEnum):
    OK = 0
    LEVEL_OUT = 1
    SHUTDOWN = 2


@dataclass
class Supervisor:
    auto_arm: bool = True

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.armed = self.auto_arm
        self.armed_at = 0.0
        self.locked = False
        self.crashed = False
        self.tumbled = False
        self.tumbled_since = math.inf
        self.flying = False
        self.levelling_out = False  # F's WarningLevelOut state
        self.thrust_at = -math.inf  # the last step with a motor above idle thrust
        self.landed_at = math.inf  # when flying last ended (F's Landed state), inf while flying or not yet flown
        self.emergency_watchdog_deadline = math.inf
        self.lock_reason = ""

    @property
    def can_be_armed(self) -> bool:
        return not (self.locked or self.crashed or self.tumbled)

    @property
    def can_fly(self) -> bool:
        return self.armed and self.can_be_armed

    def bitfield(self, hl_active: bool, hl_finished: bool) -> int:
        bits = {
            Bit.CAN_BE_ARMED: self.can_be_armed and not self.armed,  # F: only in PreFlChecksPassed
            Bit.ARMED: self.armed,
            Bit.AUTO_ARM: self.auto_arm,
            Bit.CAN_FLY: self.can_fly,
            Bit.FLYING: self.flying,
            Bit.TUMBLED: self.tumbled,
            Bit.LOCKED: self.locked,
            Bit.CRASHED: self.crashed,
            Bit.HL_ACTIVE: hl_active,
            Bit.HL_TRAJECTORY_FINISHED: hl_finished,
            Bit.HL_DISABLED: False,
        }
        return sum(1 << bit for bit, on in bits.items() if on)

    def lock(self, reason: str) -> None:
        """ExceptFreeFall then Locked: motors off until reboot."""
        self.locked = True
        self.armed = False
        self.lock_reason = self.lock_reason or reason

    def request_arming(self, arm: bool, now: float) -> bool:
        """F supervisorRequestArming: an arming needs the preflight checks passed; a disarm is always granted. A
        vehicle disarmed while flying goes, as from an emergency stop, through ExceptFreeFall to Locked (F's
        Flying state leaves on "not armed"; docs/lab-path.md §11)."""
        if arm and not self.can_be_armed:
            return False
        if self.flying and not arm:
            self.lock("disarmed in flight")
        self.armed = arm
        self.armed_at = now
        return True

    def request_crash_recovery(self) -> bool:
        if self.tumbled or self.locked:
            return False
        self.crashed = False
        return True

    def feed_emergency_watchdog(self, now: float) -> None:
        self.emergency_watchdog_deadline = now + EMERGENCY_STOP_WATCHDOG_S

    def update(
        self,
        now: float,
        thrust_over_idle: bool,
        on_ground: bool,
        impact_speed: float,
        crash_speed: float,
        preflight_timeout_s: float,
        landing_timeout_s: float,
    ) -> None:
        """Once per physics step: flying state, crashes, the e-stop watchdog, preflight and landing disarm.

        Flying follows the motors, not the height (F isFlyingCheck): it starts with the first step of a motor above
        idle thrust, on the floor too, and ends IS_FLYING_HYSTERESIS_S after the last one. Without auto-arm the
        firmware disarms when armed that long without flying (prefltTimeout, ReadyToFly) or landed that long
        (landedTimeout, Landed -> Reset); with auto-arm it arms itself again at once, so it stays armed."""
        if now > self.emergency_watchdog_deadline:
            self.lock("emergency-stop watchdog expired")
            self.emergency_watchdog_deadline = math.inf
        if impact_speed > crash_speed:
            self.tumbled = True
            self.crashed = True
            self.tumbled_since = now
        if self.tumbled and on_ground and now - self.tumbled_since > TUMBLE_RIGHTING_S:
            self.tumbled = False
        if thrust_over_idle:
            self.thrust_at = now
        was_flying = self.flying
        # F reports flying in its Flying and WarningLevelOut states only: not once locked or crashed.
        self.flying = not (self.locked or self.crashed) and (
            now - self.thrust_at < IS_FLYING_HYSTERESIS_S or self.levelling_out
        )
        if self.flying:
            self.landed_at = math.inf
        elif was_flying:
            self.landed_at = now
        if not self.armed or self.auto_arm or self.flying:
            return
        landed = self.landed_at < math.inf
        if (landed and now - self.landed_at > landing_timeout_s) or (
            not landed and now - self.armed_at > preflight_timeout_s
        ):
            self.armed = False
            self.landed_at = math.inf

    def commander_watchdog(self, setpoint_age: float) -> WatchdogStage:
        """Once per physics step, before the controller: F's Flying -> WarningLevelOut -> ExceptFreeFall -> Locked.
        Only a flying vehicle levels out and locks; levelling out keeps it flying (WarningLevelOut leads back to
        Flying or on to the lock, never to Landed), so one left without setpoints after its motors stopped, e.g. by
        a bare stop setpoint, still locks 2 s later (docs/lab-path.md §11)."""
        stage = WatchdogStage.OK
        if self.flying and setpoint_age > SETPOINT_SHUTDOWN_S:
            stage = WatchdogStage.SHUTDOWN
            self.lock("commander watchdog: no setpoint for 2 s")
        elif self.flying and setpoint_age > SETPOINT_LEVEL_OUT_S:
            stage = WatchdogStage.LEVEL_OUT
        self.levelling_out = stage is WatchdogStage.LEVEL_OUT
        return stage

    def handle(self, channel: int, payload: bytes, now: float, hl_active: bool, hl_finished: bool) -> bytes | None:
        cmd = payload[0]
        if channel == INFO_CHANNEL:
            bits = self.bitfield(hl_active, hl_finished)
            if cmd == INFO_BITFIELD:
                return struct.pack("<BH", cmd | REPLY_FLAG, bits)
            if 1 <= cmd < INFO_BITFIELD:
                return struct.pack("<BB", cmd | REPLY_FLAG, (bits >> (cmd - 1)) & 1)
            return None
        if cmd == CMD_ARM and len(payload) >= 2:
            ok = self.request_arming(bool(payload[1]), now)
            return struct.pack("<BBB", cmd | REPLY_FLAG, ok, self.armed)
        if cmd == CMD_CRASH_RECOVERY:
            ok = self.request_crash_recovery()
            return struct.pack("<BBB", cmd | REPLY_FLAG, ok, not self.crashed)
        if cmd == CMD_EMERGENCY_STOP:
            self.lock("emergency stop")
        elif cmd == CMD_EMERGENCY_STOP_WATCHDOG:
            self.feed_emergency_watchdog(now)
        return None
