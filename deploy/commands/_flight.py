"""What fly, dry-run and check print at the end of a flight (shared by those commands)."""

from __future__ import annotations


def print_preflight(report) -> None:
    for check in report.checks:
        mark = "ok  " if check.passed else "FAIL"
        print(f"  [{mark}] {check.vehicle:>8}  {check.name:<20} {check.detail}")


def print_summary(summary) -> int:
    """Prints the flight's summary; returns the command's exit status."""
    if not summary.preflight.passed:
        print("preflight failed, nothing took off:")
        print_preflight(summary.preflight)
        return 1
    print(f"flight finished in {summary.duration_s:.1f} s: {summary.policy_steps} policy steps, {summary.ticks} ticks")
    for name, mode in summary.final_modes.items():
        print(f"  {name}: {mode}")
    stats = summary.recorder_stats
    if stats is not None:
        print(f"log: {summary.log_path} ({stats.written} messages, {stats.dropped} dropped, {stats.errors} errors)")
    warnings = [line for line in summary.events if "->" not in line]
    if warnings:
        print(f"{len(warnings)} event(s) besides mode changes, first ones:")
        for line in warnings[:10]:
            print("  " + line)
    print(f"replay it: cfswarm replay {summary.log_path} --verify")
    return 0 if summary.ok else 1
