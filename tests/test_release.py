"""The names and the version a release carries (docs/release.md).

- One version: the workspace's (``Cargo.toml``), the installed distribution's metadata,
  ``nsb.__version__`` (the extension's) and the daemon's ``--version`` agree.
- One distribution provides ``nsb``: ``nullspace-bypass`` (the index's ``nsb`` is another project,
  and a venv set up before the rename must not keep the old one beside it).
- Every install hint of the installed package names that distribution, with an extra it declares.
- No file of the repository tells a user to install the registry's ``nsb``, ``nsb-core`` or
  ``nsb-py`` (other projects'); scripts/release_check.sh checks that the hint resolves to this wheel.
"""

from __future__ import annotations

import importlib.metadata
import re
import subprocess
from pathlib import Path

import pytest
from conftest import REPO

import nsb
import nsb.cli

DIST = "nullspace-bypass"
"""The Python distribution (wheel and sdist); also the core crate's package name."""

TIMEOUT = 900
"""Bound on the daemon's build and run, s (a release build of the example, if cargo test has not
built it already)."""


def _workspace_version() -> str:
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    with open(REPO / "Cargo.toml", "rb") as f:
        return str(tomllib.load(f)["workspace"]["package"]["version"])


def test_one_version_everywhere() -> None:
    version = _workspace_version()
    assert importlib.metadata.version(DIST) == version
    assert nsb.__version__ == version
    daemon = subprocess.run(
        ["cargo", "run", "--release", "-q", "-p", DIST, "--example", "daemon", "--", "--version"],
        cwd=REPO, capture_output=True, text=True, timeout=TIMEOUT, check=True,
    )  # fmt: skip
    assert daemon.stdout == f"daemon {DIST} {version}\n"


def test_one_distribution_provides_nsb() -> None:
    assert importlib.metadata.packages_distributions()["nsb"] == [DIST]
    assert importlib.metadata.distribution(DIST).metadata["License-Expression"] == "MIT OR Apache-2.0"


REQUIREMENT = re.compile(r"'([\w.-]+)\[([\w,{}]+)\]'")
"""A quoted requirement with extras, as the package's install hints write it (``'dist[sim]'``)."""


def test_install_hints_name_this_distribution() -> None:
    extras = set(importlib.metadata.metadata(DIST).get_all("Provides-Extra") or [])
    sources = sorted(Path(nsb.__file__).parent.rglob("*.py"))
    hints = [(path.name, m[1], m[2]) for path in sources for m in REQUIREMENT.finditer(path.read_text())]
    # cli.py (the extra each command needs), video.py, sweep.py: a hint not found is a hint not checked.
    assert {name for name, _, _ in hints} >= {"cli.py", "video.py", "sweep.py"}, hints
    for name, dist, named in hints:
        assert dist == DIST, (name, dist)
        assert set(named.split(",")) - {"{extra}"} <= extras, (name, named, extras)
    # The extras cli.py formats into its hint.
    assert set(nsb.cli.EXTRAS.values()) <= extras


OTHER_PROJECTS = re.compile(
    r"pip3? (?:install|download)[^\n#`;|]*? '?nsb(?:-py)?(?![\w.-])"
    r"|(?<![\w./-])nsb(?:-py)?\["
    r"|cargo (?:add|install) nsb(?:-core)?(?![\w.-])"
    r"""|^\s*nsb(?:-core|-py)?\s*=\s*[{"]\s*(?:path|version|\d)""",
    re.MULTILINE,
)
"""A line that names another project on a registry: ``pip install nsb``, a requirement ``nsb[...]``,
``cargo add nsb``, a Cargo dependency on ``nsb``, ``nsb-core`` or ``nsb-py`` by that name."""


def test_no_file_installs_another_project() -> None:
    listed = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True, timeout=60)
    files = listed.stdout.decode().split("\0")
    this = str(Path(__file__).resolve().relative_to(REPO))  # its examples below match, by design
    text_files = [f for f in files if f and f != this and (REPO / f).is_file() and not (REPO / f).is_symlink()]
    assert "README.md" in text_files and "pyproject.toml" in text_files
    found = []
    for name in text_files:
        text = (REPO / name).read_bytes()[:1_000_000].decode("utf-8", errors="ignore")
        found += [f"{name}: {m[0]!r}" for m in OTHER_PROJECTS.finditer(text)]
    assert found == []


@pytest.mark.parametrize(
    "line",
    [
        "pip install nsb",
        "pip install --quiet 'nsb[sim]'",
        "  pip install -c constraints.txt nsb-py",
        'nsb-core = { path = "../crates/nsb-core" }',
        'nsb = "0.3"',
        "cargo add nsb-core",
        "with `nsb[sim,video]`",
    ],
)
def test_other_projects_pattern_catches(line: str) -> None:
    assert OTHER_PROJECTS.search(line)


@pytest.mark.parametrize(
    "line",
    [
        'nsb = "nsb.cli:main"',
        "pip install 'nullspace-bypass[sim]'",
        "cargo test -p nullspace-bypass",
        "crates/nsb-core/src/lib.rs",
        "python -m nsb experiment",
        "pip install dist/wheels/nullspace_bypass-0.1.0.whl",
        "pip install 'x.whl[sim]'    # + nsb experiment, nsb plot, nsb.sim",
        "`pip install` the wheel, then `nsb info`",
    ],
)
def test_other_projects_pattern_spares(line: str) -> None:
    assert not OTHER_PROJECTS.search(line)
