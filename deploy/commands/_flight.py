"""What fly, dry-run and check share: loading the configuration, the session around a flight (signals,
virtual lab, mocap and links, each closed on the way out), and what they print at the end of a flight."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

from cfswarm.deploy.commands._question import ask_yes_no
from cfswarm.deploy.config import ConfigError, FlightConfig, config_to_dict, load_config, parse_config
from cfswarm.deploy.radio.base import LinkError
from cfswarm.deploy.radio.factory import VehicleSwarm
from cfswarm.deploy.station.events import Severity
from cfswarm.deploy.station.exit_codes import ExitCode
from cfswarm.deploy.station.phases import PreflightReport
from cfswarm.deploy.station.runner import FlightAborted, FlightSummary, Interrupted, OperatorSignals, mocap_source
from cfswarm.mocap.source import MocapError, MocapSource

# The last argument: the VirtualLab of a virtual session (its radios' counters), else None.
Flight = Callable[[FlightConfig, MocapSource, VehicleSwarm, OperatorSignals, object], FlightSummary]


def load_flight_config(path: str | Path, duration_s: float | None = None) -> FlightConfig | None:
    """The validated configuration, or None after printing every problem found; the command then exits
    with ExitCode.USAGE. A `--duration` override is validated by the configuration's own rule for
    mission.duration_s (NaN, infinities, zero and negatives refused with the allowed range), so that no
    flight writes a log whose recorded configuration replay would refuse."""
    try:
        cfg = load_config(path)
        if duration_s is not None:
            data = config_to_dict(cfg)
            data["mission"]["duration_s"] = duration_s
            cfg = parse_config(data, f"--duration {duration_s}", Path(path).parent)
    except ConfigError as error:
        print(error, file=sys.stderr)
        return None
    return cfg


@contextlib.contextmanager
def mocap_and_vehicles(cfg: FlightConfig) -> Iterator[tuple[MocapSource, VehicleSwarm]]:
    """The mocap source and the connected vehicles of `cfg`, both closed on the way out."""
    source = mocap_source(cfg)
    try:
        with VehicleSwarm(
            cfg.vehicles,
            estop_watchdog=cfg.safety.estop_watchdog,
            telemetry_hz=cfg.radio.telemetry_hz,
            workers=cfg.radio.workers,
        ) as swarm:
            yield source, swarm
    finally:
        source.close()


def run_session(
    command: str,
    cfg: FlightConfig,
    flight: Flight,
    virtual: bool = False,
    before_lab: contextlib.AbstractContextManager | None = None,
) -> FlightSummary | ExitCode:
    """Sets up (`before_lab`, e.g. a distributed dry-run's agents; the virtual lab when `virtual`; then the mocap
    and the links), runs `flight` and closes it all, under the command's stop-signal handler: the summary, or the
    exit code of what ended the session before a flight (printed, never a traceback)."""
    from cfswarm.deploy.station.virtual_lab import VirtualLab

    with OperatorSignals() as signals:
        try:
            with contextlib.ExitStack() as stack:
                if before_lab is not None:
                    stack.enter_context(before_lab)
                lab = stack.enter_context(VirtualLab(cfg)) if virtual else None
                cfg = lab.cfg if lab is not None else cfg
                source, swarm = stack.enter_context(mocap_and_vehicles(cfg))
                summary = flight(cfg, source, swarm, signals, lab)
                signals.defer()  # from here on a signal must not cut the log's or the lab's closing short
            return summary
        except Interrupted as stop:
            print(
                f"{command}: {stop.signal.name} before takeoff: nothing took off; links, mocap and "
                f"{'virtual lab ' if virtual else ''}closed",
                file=sys.stderr,
            )
            return ExitCode.OPERATOR_ABORT
        except FlightAborted as error:
            print(f"{command}: {error}", file=sys.stderr)
            return ExitCode.USAGE
        except ConfigError as error:  # what only the virtual lab can find, e.g. no floor room for the swarm
            print(error, file=sys.stderr)
            return ExitCode.USAGE
        except (LinkError, MocapError) as error:
            print(f"{command}: {error}", file=sys.stderr)
            return ExitCode.CONNECT_FAILED
        except (OSError, RuntimeError) as error:
            print(f"{command} failed: {error}", file=sys.stderr)
            return ExitCode.ERROR


def radios_can_carry(command: str, cfg: FlightConfig, virtual: bool = False, show_load: bool = False) -> bool:
    """The radios' expected load (docs/radio-model.md §7): printed when `show_load`; False after printing why
    and the fix when a radio cannot carry the flight (the command then exits with ExitCode.USAGE)."""
    from cfswarm.deploy.radio.crazyradio import load_report

    lines, problems = load_report(cfg, virtual)
    if show_load:
        for line in lines:
            print("  " + line)
    if problems:
        print(f"{command}: the radios cannot carry this flight:", file=sys.stderr)
        for problem in problems:
            print(f"  - {problem}", file=sys.stderr)
    return not problems


def print_preflight(report) -> None:
    print("\n".join(preflight_lines(report)))


def preflight_lines(report) -> list[str]:
    return [
        f"  [{'ok  ' if check.passed else 'FAIL'}] {check.vehicle:>8}  {check.name:<20} {check.detail}"
        for check in report.checks
    ]


def go_no_go(command: str, assume_yes: bool) -> Callable[[PreflightReport], bool]:
    """The question after a passed preflight: its table, then take off? `assume_yes` (--yes, a scripted run)
    takes off at once; without a terminal on stdin only a dry-run gets here (fly refuses first) and proceeds.
    A stop signal at the question (Ctrl-C) is one before takeoff: nothing takes off (docs/flight-operations.md §3.1)."""

    def confirm(report: PreflightReport) -> bool:
        print("preflight passed:")
        print_preflight(report)
        if assume_yes:
            print(f"{command}: taking off (--yes)", flush=True)
            return True
        if not sys.stdin.isatty():
            print(f"{command}: no terminal on stdin to ask: taking off", flush=True)
            return True
        return ask_yes_no("take off? [y/N] (the preflight runs again first) ")

    return confirm


def print_summary(summary: FlightSummary) -> ExitCode:
    """Prints the flight's summary, how each vehicle ended and why; returns the command's exit status. A
    terminal that is gone (SIGHUP, a closed SSH session) loses the text, never the status."""
    code, lines = summarise(summary)
    with contextlib.suppress(OSError):
        print("\n".join(lines), flush=True)
    return code


def summarise(summary: FlightSummary) -> tuple[ExitCode, list[str]]:
    if not summary.preflight.passed:
        return ExitCode.PREFLIGHT_REFUSED, ["preflight failed, nothing took off:", *preflight_lines(summary.preflight)]
    if summary.declined:
        return ExitCode.PREFLIGHT_REFUSED, ["the operator said no at the go/no-go: nothing took off"]
    outcome = summary.outcome
    code = outcome.code
    lines = [
        f"flight finished in {summary.duration_s:.1f} s: {summary.policy_steps} policy steps, {summary.ticks} "
        f"ticks; exit {code.value}: {code.meaning}"
    ]
    lines += [f"  {vehicle.name}: {vehicle.describe()}" for vehicle in outcome.vehicles]
    if outcome.failed_steps or outcome.invalid_actions:
        lines.append(
            f"policy: {outcome.failed_steps} of {summary.policy_steps} steps failed, "
            f"{outcome.invalid_actions} non-finite actions (those agents hovered)"
        )
    if outcome.signals:
        lines.append(f"operator: {', '.join(outcome.signals)} received in flight")
    stats = summary.recorder_stats
    if stats is not None:
        lines.append(
            f"log: {summary.log_path} ({stats.written} messages, {stats.dropped} dropped, {stats.errors} errors)"
        )
    notable = [event for event in summary.events if event.severity >= Severity.WARNING]
    if notable:
        errors = sum(event.severity is Severity.ERROR for event in notable)
        lines.append(f"{len(notable) - errors} warning(s), {errors} error(s); the first ones:")
        lines += [
            f"  {(event.t_ns - summary.start_ns) / 1e9:7.2f} s  {event.severity.name.lower():<7}  {event.text}"
            for event in notable[:10]
        ]
    lines += summary.radio_lines
    lines.append(f"replay it: cfswarm replay {summary.log_path} --verify")
    return code, lines
