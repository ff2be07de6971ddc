"""Shared fixtures; and a guard that the tests run against the installed package.

The tests must exercise the wheel installed in the virtualenv (with its bundled URDF), never
the source folder ``python/``: if ``nsb`` was imported from anywhere but site-packages, the
whole session stops with an explanation.
"""

from __future__ import annotations

import os
import sysconfig
from pathlib import Path

import pytest

# Offscreen rendering (tests/test_video.py) through EGL: MuJoCo picks its GL backend when it is
# first imported, so this must come before any test module imports mujoco.
if not os.environ.get("MUJOCO_GL"):
    os.environ["MUJOCO_GL"] = "egl"

import nsb  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
XARM7_URDF = REPO / "crates" / "nsb-core" / "tests" / "data" / "xarm7.urdf"
XARM7_TCP = "link_tcp"


def _check_installed() -> None:
    """Fails loudly unless ``nsb`` comes from this interpreter's site-packages."""
    location = Path(nsb.__file__).resolve().parent
    site = Path(sysconfig.get_paths()["purelib"]).resolve()
    platsite = Path(sysconfig.get_paths()["platlib"]).resolve()
    if not (location.is_relative_to(site) or location.is_relative_to(platsite)):
        raise pytest.UsageError(
            f"nsb was imported from {location}, not from site-packages ({site}): the tests must "
            "run against the installed wheel. Run `bash scripts/test.sh` (or install with "
            "`bash scripts/setup.sh` and run pytest with --import-mode=importlib from tests/)."
        )


_check_installed()


@pytest.fixture(scope="session")
def panda() -> nsb.Robot:
    """The bundled Panda."""
    return nsb.Robot()


@pytest.fixture(scope="session")
def panda_urdf_text() -> str:
    """Text of the bundled Panda URDF."""
    return Path(nsb.PANDA_URDF).read_text()
