"""The compiled copies of the step (nsb_core::cpu): which one runs, and that they agree bit for bit.

The oracle for "which copies this CPU can run" is /proc/cpuinfo's flags, read here (not the
library's detection); the oracle for the results is the portable copy, which every agreement test
(Pinocchio, the independent reference controller) checks.
"""

import pathlib
import platform

import numpy as np
import pytest

import nsb

# x86-64-v3 (what the fast copy is compiled for), as Linux names the flags; LZCNT is "abm".
V3_FLAGS = {"avx2", "fma", "bmi1", "bmi2", "abm", "movbe", "f16c"}


def cpu_flags() -> set[str]:
    cpuinfo = pathlib.Path("/proc/cpuinfo")
    if not cpuinfo.exists():
        return set()
    for line in cpuinfo.read_text().splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


HAS_V3 = platform.machine() == "x86_64" and V3_FLAGS <= cpu_flags()


def test_the_fastest_supported_copy_runs_by_default():
    assert nsb.CODE_PATHS == ("portable", "x86-64-v3")
    controller = nsb.Controller()
    assert controller.code_path == ("x86-64-v3" if HAS_V3 else "portable")
    controller.code_path = "portable"
    assert controller.code_path == "portable"


def test_an_unknown_or_unsupported_code_path_is_an_input_error_and_changes_nothing():
    controller = nsb.Controller()
    before = controller.code_path
    with pytest.raises(nsb.InputError, match="code_path"):
        controller.code_path = "avx512"
    assert controller.code_path == before
    if not HAS_V3:
        with pytest.raises(nsb.InputError, match="code_path"):
            controller.code_path = "x86-64-v3"
        assert controller.code_path == before


@pytest.mark.skipif(not HAS_V3, reason="this CPU has no x86-64-v3 (AVX2, FMA, BMI): one copy only")
@pytest.mark.parametrize("variant", nsb.VARIANTS)
@pytest.mark.parametrize("books", nsb.BOOKS)
def test_copies_agree_bit_for_bit(variant, books):
    """A jerky walk with pushes every fourth step (empties the tank with the larger ones), both
    copies side by side: every torque and every report row equal as bits."""
    rng = np.random.default_rng(11)
    controllers = {}
    for path in nsb.CODE_PATHS:
        controllers[path] = nsb.Controller(variant=variant, books=books)
        controllers[path].code_path = path
    q = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
    for k in range(1500):
        dq = rng.normal(0.0, 0.6, 7)
        q = q + 1e-3 * dq
        wrench = rng.normal(0.0, 25.0 if k > 750 else 8.0, 6) if k % 4 == 0 else None
        torques = [c.step(q, dq, wrench=wrench) for c in controllers.values()]
        rows = [c.report_row() for c in controllers.values()]
        assert torques[0].view(np.uint64).tolist() == torques[1].view(np.uint64).tolist(), k
        assert rows[0].view(np.uint64).tolist() == rows[1].view(np.uint64).tolist(), k
