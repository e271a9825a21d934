"""The README's import arrows are the code's: every `import` of every tracked module, read with ast, is in
the list, and every listed arrow is still in the code.

A unit is a top-level package (`consensus`, `policy`, `mocap`, the `cfswarm` root) or, inside `deploy`, one
subpackage (`deploy.station`) or top-level module (`deploy.config`); `deploy` alone is its `__init__`. A module
of the root package other than its `__init__` and `__main__` (`cfswarm.worker_process`) is a unit too. The
list is the fenced `arrows` block of README.md's architecture section, one line per unit:
`deploy.radio -> deploy.config, mocap`, or `consensus -> (none)`.
"""

from __future__ import annotations

import ast
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# cfswarm.<name> -> its folder in the repository (setup.py maps them the same way)
PACKAGE_FOLDERS = {
    "cfswarm": "cfswarm",
    "consensus": "consensus",
    "policy": "policy",
    "mocap": "mocap",
    "deploy": "deploy",
}
SPLIT_PACKAGE = "deploy"
ROOT_PACKAGE = "cfswarm"
ROOT_FILES = ("__init__.py", "__main__.py")  # the root package's own unit; its other modules are units of their own
ARROWS_BLOCK = re.compile(r"^```arrows\n(?P<body>.*?)^```", re.MULTILINE | re.DOTALL)


def module_file(module: str, root: Path = ROOT) -> Path | None:
    """The file (or package folder) of a dotted `cfswarm...` module name, if it is one of ours."""
    parts = module.split(".")
    if parts[0] != "cfswarm":
        return None
    if len(parts) == 1:
        return root / "cfswarm"
    if len(parts) == 2 and (root / ROOT_PACKAGE / f"{parts[1]}.py").is_file():
        return root / ROOT_PACKAGE / f"{parts[1]}.py"
    if parts[1] not in PACKAGE_FOLDERS or parts[1] == "cfswarm":
        return None
    base = root / PACKAGE_FOLDERS[parts[1]]
    path = base.joinpath(*parts[2:])
    if path.is_dir():
        return path
    if path.with_suffix(".py").is_file():
        return path.with_suffix(".py")
    return None


def unit_of(module: str, root: Path = ROOT) -> str | None:
    """The unit a dotted module name belongs to, or None for anything that is not cfswarm's."""
    parts = module.split(".")
    if parts[0] != "cfswarm":
        return None
    if len(parts) == 1:
        return "cfswarm"
    root_module = root / ROOT_PACKAGE / f"{parts[1]}.py"
    if root_module.is_file():
        return ROOT_PACKAGE if root_module.name in ROOT_FILES else f"{ROOT_PACKAGE}.{parts[1]}"
    if parts[1] not in PACKAGE_FOLDERS or parts[1] == "cfswarm":
        return None
    if parts[1] == SPLIT_PACKAGE and len(parts) > 2 and module_file(".".join(parts[:3]), root) is not None:
        return f"{SPLIT_PACKAGE}.{parts[2]}"
    return parts[1]


def unit_of_file(path: Path, root: Path = ROOT) -> str:
    parts = path.relative_to(root).parts
    if parts[0] == ROOT_PACKAGE and len(parts) == 2 and parts[1] not in ROOT_FILES:
        return f"{ROOT_PACKAGE}.{path.stem}"
    if parts[0] != SPLIT_PACKAGE:
        return parts[0]
    if len(parts) == 2:
        return SPLIT_PACKAGE if parts[1] == "__init__.py" else f"{SPLIT_PACKAGE}.{path.stem}"
    return f"{SPLIT_PACKAGE}.{parts[1]}"


def module_name(path: Path, root: Path = ROOT) -> str:
    relative = path.relative_to(root).with_suffix("")
    parts = list(relative.parts)
    if parts[0] != "cfswarm":
        parts.insert(0, "cfswarm")
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported_modules(path: Path, root: Path = ROOT) -> set[str]:
    """Every module a file imports, anywhere in it (functions and TYPE_CHECKING blocks too)."""
    name = module_name(path, root)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(anchor + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            for alias in node.names:
                # `from cfswarm.deploy import commands` imports the module cfswarm.deploy.commands
                candidate = f"{base}.{alias.name}"
                found.add(candidate if module_file(candidate, root) is not None else base)
    return found


def package_files(root: Path = ROOT) -> list[Path]:
    """The packages' .py files: those git tracks in a checkout (what a clone has), else every one."""
    folders = sorted(set(PACKAGE_FOLDERS.values()))
    if (root / ".git").exists():
        listed = subprocess.run(
            ["git", "ls-files", "-z", "--", *folders], cwd=root, capture_output=True, check=True
        ).stdout.decode()
        return sorted(root / name for name in listed.split("\0") if name.endswith(".py") and (root / name).is_file())
    return sorted(path for folder in folders for path in (root / folder).rglob("*.py"))


def import_arrows(root: Path = ROOT) -> dict[str, set[str]]:
    """unit -> the other units its modules import (every unit present, with an empty set if none)."""
    arrows: dict[str, set[str]] = {}
    for path in package_files(root):
        source = unit_of_file(path, root)
        targets = arrows.setdefault(source, set())
        for imported in imported_modules(path, root):
            target = unit_of(imported, root)
            if target is not None and target != source:
                targets.add(target)
    return arrows


def listed_arrows(readme: str) -> dict[str, set[str]]:
    block = ARROWS_BLOCK.search(readme)
    if block is None:
        raise AssertionError("README.md has no ```arrows block in its architecture section")
    listed: dict[str, set[str]] = {}
    for lineno, line in enumerate(block.group("body").splitlines(), 1):
        if not line.strip():
            continue
        source, arrow, targets = line.partition("->")
        if not arrow:
            raise AssertionError(f"arrows block line {lineno} is not `unit -> unit, unit`: {line!r}")
        names = {t.strip() for t in targets.split(",") if t.strip() and t.strip() != "(none)"}
        listed[source.strip()] = names
    return listed


def arrow_differences(code: dict[str, set[str]], listed: dict[str, set[str]]) -> list[str]:
    differences = []
    for unit in sorted(code.keys() - listed.keys()):
        differences.append(f"{unit} is in the code but not in the list")
    for unit in sorted(listed.keys() - code.keys()):
        differences.append(f"{unit} is listed but no such package or module exists")
    for unit in sorted(code.keys() & listed.keys()):
        for target in sorted(code[unit] - listed[unit]):
            differences.append(f"{unit} -> {target} is imported but not listed")
        for target in sorted(listed[unit] - code[unit]):
            differences.append(f"{unit} -> {target} is listed but nothing imports it any more")
    return differences


def test_readme_arrows_match_the_imports():
    differences = arrow_differences(import_arrows(), listed_arrows((ROOT / "README.md").read_text(encoding="utf-8")))
    assert not differences, (
        "README.md's import arrows and the code disagree; fix the import or the list:\n" + "\n".join(differences)
    )


def test_the_layering_rule_holds():
    """consensus imports no other cfswarm package, policy only consensus, mocap none; nobody imports deploy. The
    root package's helper modules import nothing of cfswarm, and any package may import them."""
    arrows = import_arrows()
    helpers = {unit for unit in arrows if unit.startswith(f"{ROOT_PACKAGE}.")}
    assert all(arrows[helper] == set() for helper in helpers), {helper: arrows[helper] for helper in helpers}
    assert arrows["consensus"] <= helpers
    assert arrows["policy"] <= {"consensus"} | helpers
    assert arrows["mocap"] <= helpers
    outside_deploy = {unit: targets for unit, targets in arrows.items() if unit in ("consensus", "policy", "mocap")}
    assert not any(t.startswith(SPLIT_PACKAGE) for targets in outside_deploy.values() for t in targets)


# -- the checker itself -----------------------------------------------------------------------------------


@pytest.fixture()
def tiny_repo(tmp_path: Path) -> Path:
    files = {
        "cfswarm/__init__.py": "",
        "cfswarm/__main__.py": "from cfswarm.deploy import config\n",
        "cfswarm/helper.py": "import os\n",
        "consensus/__init__.py": "from .gp import x\n",
        "consensus/gp.py": "import numpy\n",
        "policy/__init__.py": "",
        "policy/env.py": "from cfswarm.consensus.gp import x\n",
        "mocap/__init__.py": "from cfswarm.helper import y\n",
        "deploy/__init__.py": "",
        "deploy/config.py": "from cfswarm.mocap import frame\n",
        "deploy/station/__init__.py": "",
        "deploy/station/loop.py": "def f():\n    from cfswarm.deploy import config\n    import cfswarm.policy.env\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    return tmp_path


def test_arrows_are_read_from_every_import_form(tiny_repo: Path):
    assert import_arrows(tiny_repo) == {
        "cfswarm": {"deploy.config"},
        "cfswarm.helper": set(),
        "consensus": set(),
        "policy": {"consensus"},
        "mocap": {"cfswarm.helper"},
        "deploy": set(),
        "deploy.config": {"mocap"},
        "deploy.station": {"deploy.config", "policy"},
    }


def test_a_missing_or_stale_arrow_is_reported(tiny_repo: Path):
    code = import_arrows(tiny_repo)
    listed = {unit: set(targets) for unit, targets in code.items()}
    listed["deploy.station"] = {"policy", "mocap"}
    del listed["deploy.config"]
    listed["deploy.gone"] = set()
    assert arrow_differences(code, listed) == [
        "deploy.config is in the code but not in the list",
        "deploy.gone is listed but no such package or module exists",
        "deploy.station -> deploy.config is imported but not listed",
        "deploy.station -> mocap is listed but nothing imports it any more",
    ]


def test_the_readme_block_is_parsed():
    readme = "text\n```arrows\nconsensus -> (none)\npolicy -> consensus\ndeploy.x -> a, b\n```\nmore\n"
    assert listed_arrows(readme) == {"consensus": set(), "policy": {"consensus"}, "deploy.x": {"a", "b"}}
