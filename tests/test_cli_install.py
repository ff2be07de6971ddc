"""The command line as a user without the extras meets it, and its output in a pipe.

- In a fresh virtualenv with only the wheel (``--no-deps``) and numpy, i.e. ``pip install nullspace-bypass``
  without ``[sim]``: ``nsb experiment``, ``nsb plot`` and ``nsb guide`` say in one line which extra to install and
  exit with 2, no traceback; ``nsb info`` (no extra needed) works, bundled URDF included.
- The progress bar redraws itself with ``\\r``: on a terminal only. Piped output (a CI log) has
  no ``\\r``; the same run on a pseudo-terminal has them (so the check can fail), unless
  ``--quiet``.
"""

from __future__ import annotations

import os
import pty
import subprocess
import sys
import termios
import venv
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO

TIMEOUT = 300
"""Bound on each subprocess, s (a pip install of numpy from its cache takes a few seconds)."""


def _wheel() -> Path:
    """The wheel scripts/setup.sh built and installed (``dist/wheels``)."""
    wheels = sorted((REPO / "dist" / "wheels").glob("nullspace_bypass-*.whl"))
    if len(wheels) != 1:
        pytest.fail(f"expected one wheel in {REPO / 'dist' / 'wheels'} (run scripts/setup.sh), found {wheels}")
    return wheels[0]


@pytest.fixture(scope="module")
def bare_venv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A new virtualenv holding nsb (the built wheel, no dependencies) and numpy, nothing else."""
    root = tmp_path_factory.mktemp("bare") / "venv"
    venv.EnvBuilder(with_pip=False).create(root)
    python = root / "bin" / "python"
    # This interpreter's pip installs into the new one (pip --python), which needs no pip itself.
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet",
         "--disable-pip-version-check", "--no-input", "--no-deps", str(_wheel()),
         f"numpy=={np.__version__}"],
        check=True, timeout=TIMEOUT,
    )  # fmt: skip
    probe = "import importlib.util as u; print([m for m in ('mujoco', 'matplotlib', 'mcap') if u.find_spec(m)])"
    found = subprocess.run([python, "-c", probe], capture_output=True, text=True, check=True, timeout=TIMEOUT)
    assert found.stdout.strip() == "[]", f"the bare venv is not bare: {found.stdout}"
    return root


def _run(args: list[str], cwd: Path, **kwargs: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=TIMEOUT, **kwargs)  # type: ignore[call-overload, no-any-return]


@pytest.mark.parametrize(
    ("command", "missing"),
    [
        (["experiment", "--duration", "0.1"], "mujoco, matplotlib, mcap"),
        (["plot", "run.mcap"], "matplotlib, mcap"),
        (["guide", "--headless", "--duration", "0.1"], "mujoco"),
    ],
)
def test_missing_extra_is_one_line_and_exit_2(
    bare_venv: Path, tmp_path: Path, command: list[str], missing: str
) -> None:
    result = _run([str(bare_venv / "bin" / "nsb"), *command], tmp_path)
    assert result.returncode == 2, result
    assert result.stdout == ""
    assert result.stderr == f"nsb {command[0]}: needs {missing} (not installed): pip install 'nullspace-bypass[sim]'\n"
    assert not (tmp_path / "out").exists()  # nothing started


def test_command_without_extra_works_in_bare_venv(bare_venv: Path, tmp_path: Path) -> None:
    result = _run([str(bare_venv / "bin" / "nsb"), "info"], tmp_path)
    assert result.returncode == 0, result.stderr
    assert "joints: 7" in result.stdout
    site_urdf = next(bare_venv.glob("lib/python*/site-packages/nsb/assets/panda/panda.urdf"))
    assert str(site_urdf) in result.stdout  # the bundled URDF, installed from the wheel


EXPERIMENT = [sys.executable, "-m", "nsb", "experiment", "--duration", "2.2", "--no-plots"]


def test_no_carriage_return_in_piped_output(tmp_path: Path) -> None:
    result = subprocess.run([*EXPERIMENT, "--out", str(tmp_path)], capture_output=True, timeout=TIMEOUT, cwd=tmp_path)
    assert result.returncode == 0, result.stderr.decode()
    assert b"simulated " in result.stdout  # the run happened and reported
    assert b"\r" not in result.stdout
    assert b"\r" not in result.stderr


def _stderr_on_a_terminal(args: list[str]) -> bytes:
    """Runs ``args`` with stderr on a pseudo-terminal; returns what it wrote there."""
    leader, follower = pty.openpty()
    attributes = termios.tcgetattr(follower)
    attributes[1] &= ~termios.OPOST  # no "\n" -> "\r\n" by the terminal: only the program's \r
    termios.tcsetattr(follower, termios.TCSANOW, attributes)
    try:
        proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=follower, stdin=subprocess.DEVNULL)
        os.close(follower)
        chunks = []
        while True:
            try:
                chunk = os.read(leader, 4096)
            except OSError:  # EIO: the child closed the terminal
                break
            if not chunk:
                break
            chunks.append(chunk)
        assert proc.wait(timeout=TIMEOUT) == 0
    finally:
        os.close(leader)
    return b"".join(chunks)


def test_progress_bar_on_a_terminal_unless_quiet(tmp_path: Path) -> None:
    shown = _stderr_on_a_terminal([*EXPERIMENT, "--out", str(tmp_path / "a")])
    assert b"\r" in shown and b"100.0 %" in shown
    quiet = _stderr_on_a_terminal([*EXPERIMENT, "--out", str(tmp_path / "b"), "--quiet"])
    assert b"\r" not in quiet
