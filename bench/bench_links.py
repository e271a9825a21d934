"""Link libraries side by side: cflib (the default backend) against Bitcraze's cflib2 and Skybrush's aiocflib.

For each library, in the same run (why: docs/decisions/010-cflib-stays-the-only-link.md §3):
1. transport: can it open `udp://` to a virtual Crazyflie (`cfswarm virtual-swarm`)? The library's own
   connect call is tried and its answer printed.
2. over a live link, where it can (only cflib can, see 1), for 1/10/30 links in this one process: connect
   time to fully connected (uncached, cached), and the client's CPU with the links idle, with a 10 Hz and a
   100 Hz log block of six floats each (cfswarm's pose block), and with 50 Hz setpoint streaming to every
   link; CPU is this process's (all of cflib's threads), the virtual swarm runs in a process of its own.
3. in-process decode of one log data packet, from the datagram's bytes to {name: value}, through each
   library's own Python parser. cflib2 decodes in Rust inside its link and exposes no parser to call; what
   it still does per sample under the GIL (an asyncio future completed through call_soon_threadsafe) is
   measured instead, as a floor.

cflib2 and aiocflib are not project dependencies: install them into a separate environment and point
--alt-python at it, e.g. `python3 -m venv /tmp/altlinks && /tmp/altlinks/bin/pip install cflib2 aiocflib`.
Without it (or where a library is missing there) that library's rows are skipped, saying so.

    .venv/bin/python bench/bench_links.py [--counts 1 10 30] [--phase-s 3] [--alt-python /tmp/altlinks/bin/python]

Figures on the shared machine are noisy: compare the libraries within one run, and note `uptime`.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time

ALT_LIBRARIES = ("cflib2", "aiocflib")
LOG_DATA_HEADER = (5 << 4) | (0x3 << 2) | 2  # port 5 (log), channel 2 (data), as a Crazyflie sends it
DECODE_PACKETS = 20_000
DECODE_REPEATS = 5
SETPOINT_PERIOD_S = 0.02  # 50 Hz
CONNECT_PROBE_S = 5.0


def sample_values(variables) -> dict[str, float]:
    """What every decoder must deliver for the datagram below: variable i has the value i."""
    return {name: float(i) for i, name in enumerate(variables)}


def log_data_datagram(variables, block_id: int) -> bytes:
    """One log data packet as the virtual Crazyflie sends it over UDP: header, block id, 24-bit ms
    timestamp, the values as little-endian floats (docs/crtp.md §2)."""
    values = sample_values(variables).values()
    return (
        bytes((LOG_DATA_HEADER, block_id)) + (123456).to_bytes(3, "little") + struct.pack(f"<{len(values)}f", *values)
    )


def decode_cost_us(decode_one, variables, packets: int = DECODE_PACKETS, repeats: int = DECODE_REPEATS) -> float:
    """Median over `repeats` of the CPU microseconds per call of `decode_one()`, once it is seen to deliver
    the datagram's values (a decoder that silently dropped the packet would time nothing)."""
    decoded = decode_one()
    if decoded != sample_values(variables):
        raise RuntimeError(f"the decoder delivered {decoded!r}, not {sample_values(variables)!r}")
    runs = []
    for _ in range(repeats):
        began = time.process_time()
        for _ in range(packets):
            decode_one()
        runs.append((time.process_time() - began) / packets * 1e6)
    return statistics.median(runs)


# --- the three libraries' decoders (each imported only where it is measured) -----------------------------------


def cflib_decoder(variables):
    """cflib 0.1.34's path for a log datagram: the UDP driver's receive thread turns the datagram into a
    CRTPPacket (crtp/udpdriver.py, UdpReceiveThread.run), then Log._new_packet_cb finds the block and
    LogConfig.unpack_log_data builds the dict and calls the block's callbacks."""
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.log import LogConfig
    from cflib.crtp.crtpstack import CRTPPacket

    cf = Crazyflie()  # no link: only its Log subsystem is used
    config = LogConfig("bench", 10)
    for name in variables:
        config.add_variable(name, "float")
    config.id = 1
    delivered: list[dict] = [{}]
    config.data_received_cb.add_callback(lambda timestamp, data, conf: delivered.__setitem__(0, data))
    cf.log.log_blocks.append(config)
    datagram = log_data_datagram(variables, config.id)

    def decode_one() -> dict:
        data = struct.unpack("B" * len(datagram), datagram)
        cf.log._new_packet_cb(CRTPPacket(header=data[0], data=data[1:]))
        return delivered[0]

    return decode_one


def aiocflib_decoder(variables):
    """aiocflib's path: CRTPPacket.from_bytes, the data-channel filter of Log.data_packets, then
    LogMessage.from_bytes (one precompiled struct for the whole block) and to_dict."""
    from aiocflib.crazyflie.log import LogBlock, LogMessage, VariableSpecification
    from aiocflib.crtp.crtpstack import CRTPPacket

    class TocOwner:  # LogBlock.add_variable reads only its owner's TOC by name
        _variables_by_name = {
            name: VariableSpecification(id=i, type=0x07, group=name.split(".")[0], name=name.split(".")[1])
            for i, name in enumerate(variables)
        }

    block = LogBlock(TocOwner())
    for name in variables:
        block.add_variable(name)
    # As LogBlock.submit compiles it once the Crazyflie accepted the block (crazyflie/log.py, submit).
    block._struct = struct.Struct("<" + "".join(item.fetch_as.struct.format[1:] for item in block.items))
    block.id = 1
    datagram = log_data_datagram(variables, block.id)

    def decode_one() -> dict | None:
        packet = CRTPPacket.from_bytes(datagram)
        if packet.channel == 2 and len(packet.data) >= 4:
            return LogMessage.from_bytes(packet.data, block=block).to_dict()
        return None

    return decode_one


def asyncio_handoff_us(variables, samples: int = DECODE_PACKETS, repeats: int = DECODE_REPEATS) -> float:
    """CPU microseconds per sample of the Python side that cflib2's LogStream.next() cannot avoid: a new
    asyncio future per call, the sample's dict, the result handed to the event loop with
    call_soon_threadsafe (how pyo3-async-runtimes completes a future), the loop's wake-up and the
    coroutine's resumption. A floor: the tokio task per call and the foreign thread's GIL hand-off are
    left out, and so is the Rust decode (off the GIL)."""
    expected = sample_values(variables)
    names, values = tuple(expected), tuple(expected.values())

    async def handoffs() -> float:
        loop = asyncio.get_running_loop()
        began = time.process_time()
        for _ in range(samples):
            future = loop.create_future()
            loop.call_soon_threadsafe(future.set_result, dict(zip(names, values)))
            sample = await future
        if sample != expected:
            raise RuntimeError(f"the hand-off delivered {sample!r}, not {expected!r}")
        return (time.process_time() - began) / samples * 1e6

    return statistics.median(asyncio.run(handoffs()) for _ in range(repeats))


def probe_udp(library: str, uri: str) -> str:
    """The library's own connect call against `uri`: 'connected' or its error, as it words it."""
    if library == "cflib2":
        from cflib2 import Crazyflie, LinkContext

        async def connect():
            cf = await asyncio.wait_for(Crazyflie.connect_from_uri(LinkContext(), uri), CONNECT_PROBE_S)
            await cf.disconnect()

        runner = lambda: asyncio.run(connect())  # noqa: E731
    else:
        import anyio
        from aiocflib.crazyflie import Crazyflie

        async def connect():
            with anyio.fail_after(CONNECT_PROBE_S):
                async with Crazyflie(uri):
                    pass

        runner = lambda: anyio.run(connect)  # noqa: E731
    try:
        runner()
    except Exception as error:  # noqa: BLE001 - the point is to report whatever the library raises
        return f"refused: {type(error).__name__}: {error}"
    return "connected"


def library_report(library: str, uri: str, variables) -> dict | str:
    """Everything measurable about one alternative library, or why it was skipped."""
    from importlib.metadata import version
    from importlib.util import find_spec

    if find_spec(library) is None:
        return f"not installed in {sys.executable}; skipped"
    report = {"version": version(library), "udp": probe_udp(library, uri)}
    if library == "aiocflib":
        report["decode_us"] = decode_cost_us(aiocflib_decoder(variables), variables)
    else:
        report["handoff_us"] = asyncio_handoff_us(variables)
    return report


def alt_reports(alt_python: str | None, uri: str, variables) -> dict[str, dict | str]:
    """Per alternative library: its report, or why it was skipped. Run in --alt-python's interpreter (a
    child process) unless the library is importable here."""
    from importlib.util import find_spec

    reports: dict[str, dict | str] = {}
    for library in ALT_LIBRARIES:
        if find_spec(library) is not None or alt_python is None:
            reports[library] = library_report(library, uri, variables)
            if alt_python is None and isinstance(reports[library], str):
                reports[library] += " (pass --alt-python PYTHON of an environment that has it)"
            continue
        command = [alt_python, __file__, "--child", library, uri, *variables]
        done = subprocess.run(command, capture_output=True, text=True, timeout=120)
        errors = done.stderr.strip().splitlines() or ["nothing on stderr"]
        if not done.stdout.strip():
            reports[library] = f"not measured: {alt_python} failed (exit {done.returncode}: {errors[-1]})"
            continue
        reports[library] = json.loads(done.stdout)
        if done.returncode != 0 and isinstance(reports[library], dict):
            # cflib2 0.1.0 can abort at exit after its report: docs/decisions/010-cflib-stays-the-only-link.md §2.1
            reports[library]["exit"] = f"the process exited {done.returncode} after reporting: {errors[0]}"
    return reports


# --- cflib over live links ----------------------------------------------------------------------------------


class CflibLinks:
    """N connected cflib links (cached TOCs) held open across the measurement phases."""

    def __init__(self, uris: list[str], cache_dir: str):
        import cflib.crtp
        from cflib.crazyflie import Crazyflie
        from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

        cflib.crtp.init_drivers()
        self.links = [SyncCrazyflie(uri, cf=Crazyflie(rw_cache=cache_dir)) for uri in uris]
        openers = [threading.Thread(target=lambda s=s: (s.open_link(), s.wait_for_params())) for s in self.links]
        for thread in openers:
            thread.start()
        for thread in openers:
            thread.join(60.0)
        if not all(scf.is_params_updated() for scf in self.links):
            self.close()
            raise TimeoutError("not every cflib link finished connecting within 60 s")
        # One counter per link, each written by one thread only (that link's cflib thread, or the streamer).
        self.counts = [0] * len(self.links)

    def close(self) -> None:
        for scf in self.links:
            scf.close_link()

    def samples(self) -> int:
        return sum(self.counts)

    def _count(self, index: int) -> None:
        self.counts[index] += 1

    def start_logs(self, variables, period_ms: int) -> list:
        from cflib.crazyflie.log import LogConfig

        configs = []
        for index, scf in enumerate(self.links):
            config = LogConfig("bench", period_ms)
            for name in variables:
                config.add_variable(name, "float")
            config.data_received_cb.add_callback(lambda timestamp, data, conf, index=index: self._count(index))
            scf.cf.log.add_config(config)
            config.start()
            configs.append(config)
        return configs

    def stream_setpoints(self, stop: threading.Event) -> None:
        """Velocity setpoints (hover in place) to every link at 50 Hz, from one thread as the station's
        streamer does; counts what was sent."""
        next_t = time.perf_counter()
        while not stop.is_set():
            for index, scf in enumerate(self.links):
                scf.cf.commander.send_velocity_world_setpoint(0.0, 0.0, 0.0, 0.0)
                self._count(index)
            next_t += SETPOINT_PERIOD_S
            time.sleep(max(0.0, next_t - time.perf_counter()))


def measure(links: CflibLinks, seconds: float) -> tuple[float, float]:
    """(CPU fraction of a core of this process, events per second) over `seconds`, after a 0.5 s settle."""
    time.sleep(0.5)
    samples0, cpu0, wall0 = links.samples(), time.process_time(), time.perf_counter()
    time.sleep(seconds)
    cpu1, wall1, samples1 = time.process_time(), time.perf_counter(), links.samples()
    wall = wall1 - wall0
    return (cpu1 - cpu0) / wall, (samples1 - samples0) / wall


def phase(links: CflibLinks, seconds: float, start, stop) -> dict:
    """The links idle, then under the load that `start()` begins and `stop()` ends: each load against the
    idle measured just before it, so that the machine's drift between phases cancels."""
    idle_cpu, _ = measure(links, seconds)
    handle = start()
    cpu, rate = measure(links, seconds)
    stop(handle)
    return {"idle_cpu": idle_cpu, "cpu": cpu, "rate": rate}


def cflib_rows(count: int, seconds: float, variables) -> dict:
    # bench_virtual's swarm process and plain-cflib connection timing, imported here: the alternative
    # libraries' child process runs this file in an interpreter without cfswarm.
    from bench_virtual import SwarmProcess, connection_times

    def streaming():
        stop = threading.Event()
        streamer = threading.Thread(target=links.stream_setpoints, args=(stop,), daemon=True)
        streamer.start()
        return stop, streamer

    def stop_streaming(handle) -> None:
        stop, streamer = handle
        stop.set()
        streamer.join(2.0)

    def delete_logs(configs) -> None:
        for config in configs:
            config.delete()

    swarm = SwarmProcess(count)
    try:
        uncached_s, cached_s = connection_times(swarm, count)
        links = CflibLinks([f"udp://{h}:{p}" for h, p in swarm.addresses], tempfile.mkdtemp())
        try:
            return {
                "connect_uncached_s": uncached_s,
                "connect_cached_s": cached_s,
                "log_10hz": phase(links, seconds, lambda: links.start_logs(variables, 100), delete_logs),
                "log_100hz": phase(links, seconds, lambda: links.start_logs(variables, 10), delete_logs),
                "setpoints_50hz": phase(links, seconds, streaming, stop_streaming),
            }
        finally:
            links.close()
    finally:
        swarm.close()


def print_cflib_row(count: int, row: dict) -> None:
    idle = statistics.mean(row[name]["idle_cpu"] for name in ("log_10hz", "log_100hz", "setpoints_50hz"))
    print(
        f"  {count:>2} links: connect uncached {row['connect_uncached_s']:.3f} s "
        f"({row['connect_uncached_s'] / count * 1000:.0f} ms per link), cached {row['connect_cached_s']:.3f} s; "
        f"idle {idle * 100:.1f} % of a core ({idle / count * 100:.2f} % per link)"
    )
    for name, label in (("log_10hz", "10 Hz log"), ("log_100hz", "100 Hz log"), ("setpoints_50hz", "50 Hz setpoints")):
        cpu, rate, extra = row[name]["cpu"], row[name]["rate"], row[name]["cpu"] - row[name]["idle_cpu"]
        per_event_us = extra / rate * 1e6 if rate else float("nan")
        print(
            f"      {label:<15} {cpu * 100:5.1f} % of a core, {cpu / count * 100:.2f} % per link "
            f"({extra / count * 100:+.2f} % over the idle just before); {rate / count:6.1f} per s per link; "
            f"{per_event_us:.0f} us of CPU per packet over idle"
        )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", type=int, nargs="+", default=[1, 10, 30])
    parser.add_argument("--phase-s", type=float, default=3.0, help="seconds measured per phase")
    parser.add_argument("--alt-python", help="python of an environment with cflib2 and/or aiocflib installed")
    parser.add_argument("--child", nargs="+", metavar="ARG", help=argparse.SUPPRESS)  # LIBRARY URI VARIABLE...
    args = parser.parse_args()
    if args.child:
        library, uri, *variables = args.child
        print(json.dumps(library_report(library, uri, variables)))
        return 0

    from bench_virtual import SwarmProcess

    from cfswarm.deploy.radio.cflib_telemetry import POSE_VARIABLES

    one = SwarmProcess(1)
    try:
        uri = "udp://{}:{}".format(*one.addresses[0])
        reports = alt_reports(args.alt_python, uri, POSE_VARIABLES)
    finally:
        one.close()
    cflib_decode_us = decode_cost_us(cflib_decoder(POSE_VARIABLES), POSE_VARIABLES)

    from importlib.metadata import version

    floats = f"{len(POSE_VARIABLES)} floats"
    print(f"cflib {version('cflib')} (baseline): udp:// through its UDP driver (the live links below)")
    print(f"  decode of one log data packet ({floats}), in-process: {cflib_decode_us:.1f} us")
    for library, report in reports.items():
        if isinstance(report, str):
            print(f"{library}: {report}")
            continue
        print(f"{library} {report['version']}: udp:// {report['udp']}")
        if "decode_us" in report:
            print(
                f"  decode of one log data packet ({floats}), in-process: {report['decode_us']:.1f} us "
                f"({report['decode_us'] / cflib_decode_us:.2f}x cflib's)"
            )
        else:
            print(
                "  decode: in Rust inside the link, no Python-callable parser to measure without a link; "
                f"the asyncio hand-off each sample still costs under the GIL (floor): {report['handoff_us']:.1f} us "
                f"({report['handoff_us'] / cflib_decode_us:.2f}x cflib's whole decode)"
            )
        if "exit" in report:
            print(f"  note: {report['exit']}")

    print(f"cflib over udp:// to virtual Crazyflies, {args.phase_s:g} s per phase, CPU of this process:")
    for count in args.counts:
        print_cflib_row(count, cflib_rows(count, args.phase_s, POSE_VARIABLES))
    return 0


if __name__ == "__main__":
    sys.exit(main())
