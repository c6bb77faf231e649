"""Packaging a newcomer can trust: one version, a license and citation that match the
metadata, CLI commands through entry points, layering without import cycles."""

from __future__ import annotations

import ast
import re
from importlib.metadata import EntryPoint
from pathlib import Path

import pytest

import coisac_env
from coisac_env import cli
from coisac_env._version import __version__

tomllib = pytest.importorskip("tomllib")  # Python >= 3.11

ROOT = Path(__file__).resolve().parents[2]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_one_version_source():
    assert coisac_env.__version__ == __version__
    assert re.fullmatch(r"\d+\.\d+\.\d+", __version__)
    project = PYPROJECT["project"]
    assert "version" not in project and "version" in project["dynamic"]
    assert PYPROJECT["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "coisac_env._version.__version__"}
    citation = (ROOT / "CITATION.cff").read_text()
    assert re.search(rf"^version: {re.escape(__version__)}$", citation, re.M)


def test_license_file_matches_declared_license():
    declared = PYPROJECT["project"]["license"]["text"]
    assert declared == "MIT"
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "WITHOUT WARRANTY OF ANY KIND" in text
    assert re.search(r"^license: MIT$", (ROOT / "CITATION.cff").read_text(), re.M)


def test_citation_names_the_paper():
    citation = (ROOT / "CITATION.cff").read_text()
    paper = (ROOT.parent / "shared/paper/cooperative-isac-lae.tex") if (ROOT.parent / "shared").exists() else None
    title = "Cooperative ISAC for LAE: Joint Trajectory Planning, Power Allocation, and Dynamic Time Division"
    assert title in citation
    if paper is not None and paper.exists():
        tex = re.search(r"\\title\{(.*?)\}\n", paper.read_text(), re.S).group(1)
        assert " ".join(tex.replace("\\\\", " ").split()) == title


def test_version_flag(capsys):
    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"coisac {__version__}"


def test_entry_points_declare_the_builtin_commands():
    declared = PYPROJECT["project"]["entry-points"][cli.ENTRY_POINT_GROUP]
    assert declared == {command: f"{module}:register" for command, module in cli.COMMAND_MODULES.items()}


def test_plugin_commands_are_added_and_broken_plugins_skipped(monkeypatch, capsys, tmp_path):
    plugin = tmp_path / "coisac_test_plugin.py"
    plugin.write_text(
        "def register(sub):\n"
        "    p = sub.add_parser('hello', help='say hello')\n"
        "    p.set_defaults(func=lambda args: print('hello from a plugin') or 0)\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    eps = [
        EntryPoint("optimize", "optimizer.cli:register", cli.ENTRY_POINT_GROUP),  # ours: not loaded twice
        EntryPoint("hello", "coisac_test_plugin:register", cli.ENTRY_POINT_GROUP),
        EntryPoint("broken", "coisac_no_such_module:register", cli.ENTRY_POINT_GROUP),
    ]
    import importlib.metadata

    monkeypatch.setattr(importlib.metadata, "entry_points", lambda group=None: [e for e in eps if e.group == group])
    assert cli.main(["hello"]) == 0  # only the plugin named "hello" is loaded for it
    captured = capsys.readouterr()
    assert "hello from a plugin" in captured.out and "broken" not in captured.err
    assert cli.main(["no-such-command"]) == 2  # every plugin loaded to list the choices
    captured = capsys.readouterr()
    assert "skipping command plugin broken" in captured.err and "hello" in captured.err
    assert cli.main(["scenario", "list"]) == 0  # the rest of the CLI still works


def test_help_shows_defaults(capsys):
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["optimize", "--help"])
    out = capsys.readouterr().out
    assert "(default: paper-1)" in out  # --scenario
    assert "(default: False)" not in out  # flags say nothing


def _imported_packages(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


#: Who may import whom: the physics hub never imports upward; train and eval do not import each
#: other (they share plotting through coisac_env.figures).
FORBIDDEN = {
    "coisac_env": {"optimizer", "agents", "train", "eval"},
    "optimizer": {"agents", "train", "eval"},
    "agents": {"train", "eval"},
    "train": {"eval"},
}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_layering_has_no_upward_imports(package):
    bad = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        hits = _imported_packages(path) & FORBIDDEN[package]
        if hits:
            bad[str(path.relative_to(ROOT))] = sorted(hits)
    assert not bad, f"upward imports: {bad}"
