import subprocess
import sys

from cfswarm.deploy.cli import build_parser


def test_every_command_module_registers_and_has_help():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert sub.choices, "deploy/commands/ registered no command"
    for name, command in sub.choices.items():
        assert command.description, f"command {name} has no help text"


def test_console_entry_point_runs():
    result = subprocess.run([sys.executable, "-m", "cfswarm", "--version"], capture_output=True, text=True)
    assert result.returncode == 0 and "cfswarm" in result.stdout
