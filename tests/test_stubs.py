"""The installed package surface: the stubs ``nsb/_nsb.pyi`` are usable and complete, and the
command line works.

``scripts/test.sh`` runs ``python -m mypy.stubtest nsb._nsb`` (stubs vs the compiled module).
Here: the installed package type-checks under ``mypy --strict`` through its stubs and
``py.typed``, and every public name has a docstring at runtime and in the stubs.
"""

from __future__ import annotations

import ast
import inspect
import subprocess
import sys
from pathlib import Path

import nsb
import nsb._nsb

USAGE = """
import numpy as np
import numpy.typing as npt
import nsb

robot: nsb.Robot = nsb.Robot()
other = nsb.Robot.from_urdf(nsb.PANDA_URDF, nsb.PANDA_TCP)
q: list[float] = [0.0] * 7
M: npt.NDArray[np.float64] = robot.mass_matrix(q)
p, R = robot.tcp_pose(np.zeros(7))
M2, C, g, J, dJ = robot.all_terms(q, q)
names: list[str] = robot.joint_names
n: int = robot.dof
try:
    robot.gravity([1.0])
except nsb.InputError as e:
    message: str = str(e)
except nsb.NsbError:
    pass
"""

BAD_USAGE = """
import nsb
robot = nsb.Robot()
x: int = robot.mass_matrix([0.0] * 7)
robot.no_such_method()
"""


def _mypy(source: str, tmp_path: Path) -> subprocess.CompletedProcess[str]:
    script = tmp_path / "usage.py"
    script.write_text(source)
    return subprocess.run(
        [sys.executable, "-m", "mypy", "--strict", "--no-incremental", str(script)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        check=False,
    )


def test_usage_type_checks_strictly(tmp_path: Path) -> None:
    result = _mypy(USAGE, tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr


def test_misuse_is_caught_by_mypy(tmp_path: Path) -> None:
    result = _mypy(BAD_USAGE, tmp_path)
    assert result.returncode == 1, result.stdout + result.stderr
    assert "incompatible types in assignment" in result.stdout.lower()
    assert "no_such_method" in result.stdout


def test_runtime_docstrings() -> None:
    assert nsb.__doc__ and nsb._nsb.__doc__
    for name in nsb.__all__:
        obj = getattr(nsb, name)
        if inspect.isclass(obj) or callable(obj):
            assert obj.__doc__, name
    for name, member in vars(nsb.Robot).items():
        if not name.startswith("_"):
            assert member.__doc__, f"Robot.{name}"


def test_stub_docstrings_and_names() -> None:
    stub = Path(nsb._nsb.__file__).with_name("_nsb.pyi")
    assert stub.is_file(), "the stub must be installed next to the extension"
    assert Path(nsb.__file__).with_name("py.typed").is_file()
    tree = ast.parse(stub.read_text())
    defined = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.ClassDef, ast.FunctionDef)) and not node.name.startswith("_"):
            assert ast.get_docstring(node), f"stub {node.name} has no docstring"
        if isinstance(node, ast.ClassDef):
            defined.add(node.name)
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            defined.add(node.target.id)
    assert set(nsb.__all__) <= defined
    assert set(nsb.__all__) == set(nsb._nsb.__all__)


def test_command_line(tmp_path: Path) -> None:
    """The installed ``nsb`` entry point and ``python -m nsb``."""
    nsb_exe = Path(sys.executable).with_name("nsb")
    for command in ([str(nsb_exe)], [sys.executable, "-m", "nsb"]):
        info = subprocess.run([*command, "info"], cwd=tmp_path, capture_output=True, text=True, check=False)
        assert info.returncode == 0, info.stderr
        assert "panda_hand_tcp" in info.stdout and "panda_joint7" in info.stdout
        experiment = subprocess.run(
            [*command, "experiment", "--help"],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            check=False,
        )
        assert experiment.returncode == 0, experiment.stderr
        assert "experiment" in experiment.stdout
    bad = subprocess.run(
        [str(nsb_exe), "info", "--urdf", str(tmp_path / "none.urdf"), "--tcp", "x"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        check=False,
    )
    assert bad.returncode == 1 and "none.urdf" in bad.stderr


def test_repr() -> None:
    assert repr(nsb.Robot()) == "Robot(name='panda', tcp='panda_hand_tcp', dof=7)"
