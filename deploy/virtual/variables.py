"""The log variables and parameters this virtual firmware carries (names and types as in F; docs/crtp.md §2, §3).

The param TOC is the same for every vehicle. The log TOC is built per vehicle because each entry
reads that vehicle's state; its structure, and so its CRC, is identical for all of them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable

from cfswarm.deploy.virtual.log import LogVariable
from cfswarm.deploy.virtual.param import ParamSpec
from cfswarm.deploy.virtual.toc import (
    LOG_FLOAT,
    LOG_INT8,
    LOG_INT16,
    LOG_UINT8,
    LOG_UINT16,
    PARAM_CORE,
    PARAM_DOUBLE,
    PARAM_FLOAT,
    PARAM_FP16,
    PARAM_INT8,
    PARAM_INT16,
    PARAM_INT32,
    PARAM_INT64,
    PARAM_RONLY,
    PARAM_UINT8,
    PARAM_UINT16,
    PARAM_UINT32,
    PARAM_UINT64,
    Toc,
)

if TYPE_CHECKING:
    from cfswarm.deploy.virtual.crazyflie import VirtualCrazyflie


def param_toc(start_position: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Toc[ParamSpec]:
    ro = PARAM_RONLY
    specs = [
        ParamSpec("stabilizer", "estimator", PARAM_UINT8, 0),
        ParamSpec("stabilizer", "controller", PARAM_UINT8, 0),
        ParamSpec("stabilizer", "stop", PARAM_UINT8, 0),
        ParamSpec("kalman", "resetEstimation", PARAM_UINT8, 0),
        # The kalman filter starts here; the virtual swarm sets it to where each vehicle stands.
        ParamSpec("kalman", "initialX", PARAM_FLOAT, start_position[0]),
        ParamSpec("kalman", "initialY", PARAM_FLOAT, start_position[1]),
        ParamSpec("kalman", "initialZ", PARAM_FLOAT, start_position[2]),
        # F kalman_supervisor.c: the state bounds past which the estimator resets itself.
        ParamSpec("kalman", "maxPos", PARAM_FLOAT | PARAM_CORE, 100.0),
        ParamSpec("kalman", "maxVel", PARAM_FLOAT | PARAM_CORE, 10.0),
        ParamSpec("locSrv", "extPosStdDev", PARAM_FLOAT, 0.01),
        ParamSpec("locSrv", "extQuatStdDev", PARAM_FLOAT, 4.5e-3),
        ParamSpec("commander", "enHighLevel", PARAM_UINT8 | PARAM_CORE, 1),
        ParamSpec("hlCommander", "groupmask", PARAM_UINT8, 0),
        ParamSpec("supervisor", "prefltTimeout", PARAM_UINT16, 30000),
        ParamSpec("supervisor", "landedTimeout", PARAM_UINT16, 3000),
        ParamSpec("pid_attitude", "pitch_kd", PARAM_FLOAT, 0.0),
        ParamSpec("pid_attitude", "roll_kd", PARAM_FLOAT, 0.0),
        ParamSpec("posCtlPid", "xKp", PARAM_FLOAT, 2.0),
        ParamSpec("velCtlPid", "vxKp", PARAM_FLOAT, 25.0),
        ParamSpec("led", "bitmask", PARAM_UINT8, 0),
        ParamSpec("ring", "effect", PARAM_UINT8, 6, persistent=True),
        ParamSpec("ring", "headlightEnable", PARAM_UINT8, 0),
        ParamSpec("sound", "effect", PARAM_UINT8, 0, persistent=True),
        ParamSpec("deck", "bcFlow2", PARAM_UINT8 | ro, 0),
        ParamSpec("deck", "bcLighthouse4", PARAM_UINT8 | ro, 0),
        ParamSpec("deck", "bcLoco", PARAM_UINT8 | ro, 0),
        ParamSpec("deck", "bcMultiranger", PARAM_UINT8 | ro, 0),
        ParamSpec("cpu", "flash", PARAM_UINT16 | ro, 1024),
        ParamSpec("cpu", "id0", PARAM_UINT32 | ro, 0x00430036),
        ParamSpec("cpu", "id1", PARAM_UINT32 | ro, 0x31385107),
        ParamSpec("cpu", "id2", PARAM_UINT32 | ro, 0x35343936),
        ParamSpec("firmware", "revision0", PARAM_UINT32 | ro, 0x2A18FC2),
        ParamSpec("firmware", "revision1", PARAM_UINT16 | ro, 0),
        ParamSpec("firmware", "modified", PARAM_UINT8 | ro, 0),
        ParamSpec("system", "taskDump", PARAM_UINT8, 0),
        # One of every param type, so that clients' handling of each can be exercised.
        ParamSpec("typeTest", "u8", PARAM_UINT8, 200),
        ParamSpec("typeTest", "u16", PARAM_UINT16, 60000),
        ParamSpec("typeTest", "u32", PARAM_UINT32, 4000000000),
        ParamSpec("typeTest", "u64", PARAM_UINT64, 2**40 + 1),
        ParamSpec("typeTest", "i8", PARAM_INT8, -100),
        ParamSpec("typeTest", "i16", PARAM_INT16, -30000),
        ParamSpec("typeTest", "i32", PARAM_INT32, -2000000000),
        ParamSpec("typeTest", "i64", PARAM_INT64, -(2**40)),
        ParamSpec("typeTest", "fp16", PARAM_FP16, 1.5),
        ParamSpec("typeTest", "float", PARAM_FLOAT, 3.25),
        ParamSpec("typeTest", "double", PARAM_DOUBLE, 2.5e-9),
        ParamSpec("typeTest", "persistFloat", PARAM_FLOAT, 0.5, persistent=True),
    ]
    return Toc("param", specs)


def log_toc(cf: "VirtualCrazyflie") -> Toc[LogVariable]:
    entries: list[LogVariable] = []

    def add(group: str, name: str, type_id: int, read: Callable[[], float]) -> None:
        entries.append(LogVariable(group, name, type_id, read))

    for axis, i in (("x", 0), ("y", 1), ("z", 2)):
        add("stateEstimate", axis, LOG_FLOAT, lambda i=i: cf.est_position[i])
    for axis, i in (("vx", 0), ("vy", 1), ("vz", 2)):
        add("stateEstimate", axis, LOG_FLOAT, lambda i=i: cf.est_velocity[i])
    for axis, i in (("ax", 0), ("ay", 1), ("az", 2)):
        add("stateEstimate", axis, LOG_FLOAT, lambda i=i: cf.acceleration_g[i])
    for axis, i in (("roll", 0), ("pitch", 1), ("yaw", 2)):
        add("stateEstimate", axis, LOG_FLOAT, lambda i=i: cf.est_attitude_deg[i])
    for axis, i in (("qx", 0), ("qy", 1), ("qz", 2), ("qw", 3)):
        add("stateEstimate", axis, LOG_FLOAT, lambda i=i: cf.est_quaternion[i])
    for axis, i in (("x", 0), ("y", 1), ("z", 2)):
        add("stateEstimateZ", axis, LOG_INT16, lambda i=i: round(cf.est_position[i] * 1000))
    for axis, i in (("vx", 0), ("vy", 1), ("vz", 2)):
        add("stateEstimateZ", axis, LOG_INT16, lambda i=i: round(cf.est_velocity[i] * 1000))
    for axis, i in (("roll", 0), ("pitch", 1), ("yaw", 2)):
        add("stabilizer", axis, LOG_FLOAT, lambda i=i: cf.est_attitude_deg[i])
    add("stabilizer", "thrust", LOG_FLOAT, lambda: cf.thrust_pwm)
    for axis, i in (("X", 0), ("Y", 1), ("Z", 2)):
        add("kalman", f"varP{axis}", LOG_FLOAT, lambda i=i: cf.position_variance[i])
    for axis, i in (("X", 0), ("Y", 1), ("Z", 2)):
        add("kalman", f"state{axis}", LOG_FLOAT, lambda i=i: cf.est_position[i])
    for axis, i in (("x", 0), ("y", 1), ("z", 2)):
        add("acc", axis, LOG_FLOAT, lambda i=i: cf.acceleration_g[i] + (1.0 if i == 2 else 0.0))
    for axis, i in (("x", 0), ("y", 1), ("z", 2)):
        add("gyro", axis, LOG_FLOAT, lambda i=i: cf.angular_rate_dps[i])
    for motor in range(1, 5):
        add("motor", f"m{motor}", LOG_UINT16, lambda: cf.thrust_pwm)
    add("pm", "vbat", LOG_FLOAT, lambda: cf.battery_voltage)
    add("pm", "vbatMV", LOG_UINT16, lambda: round(cf.battery_voltage * 1000))
    add("pm", "batteryLevel", LOG_UINT8, lambda: cf.battery_level)
    add("pm", "state", LOG_INT8, lambda: cf.power_state)
    add("supervisor", "info", LOG_UINT16, lambda: cf.supervisor_bits)
    add("radio", "rssi", LOG_UINT8, lambda: cf.rssi)
    add("radio", "isConnected", LOG_UINT8, lambda: cf.is_connected)
    for axis, i in (("x", 0), ("y", 1), ("z", 2)):
        add("locSrv", axis, LOG_FLOAT, lambda i=i: cf.last_ext_position[i])
    for axis, i in (("qx", 0), ("qy", 1), ("qz", 2), ("qw", 3)):
        add("locSrv", axis, LOG_FLOAT, lambda i=i: cf.last_ext_quaternion[i])
    for axis, i in (("X", 0), ("Y", 1), ("Z", 2)):
        add("ext_pos", axis, LOG_FLOAT, lambda i=i: cf.last_ext_position[i])
    add("sys", "canfly", LOG_UINT8, lambda: cf.supervisor.can_fly)
    add("sys", "isFlying", LOG_UINT8, lambda: cf.supervisor.flying)
    add("sys", "isTumbled", LOG_UINT8, lambda: cf.supervisor.tumbled)
    return Toc("log", entries)
