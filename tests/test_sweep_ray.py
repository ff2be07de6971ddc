"""``nsb.sweep`` on a real local Ray instance started by the test (``ray.init(num_cpus=2)``): a
4-point sweep gives the same table as the local process executor.

Loopback only: Ray's gRPC servers listen on every interface (``0.0.0.0``/``::``, and the node's
address) whatever ``_node_ip_address`` says, and Ray 2.61 has no option to change that. So the
Ray run happens in a child process inside its own network namespace (``unshare -rn``, an
unprivileged user + network namespace) whose only interface is the loopback one, brought up
by the child: nothing Ray binds is reachable from anywhere but 127.0.0.1 / ::1 of that
namespace, and every Ray process dies with it. Skips, with the reason, where Ray is not
installed for this Python or the kernel refuses the namespace; it never passes without a run.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from nsb import experiment, sweep

pytest.importorskip("ray", reason="Ray is not installed for this Python (pip install 'nullspace-bypass[ray]')")

DURATION = 2.5
AXES = {"nullspace_stiffness": [1.0, 4.0], "hand_stiffness": [200.0, 300.0]}

CHILD = r"""
import fcntl, json, os, socket, struct, sys

# Bring the namespace's loopback interface up (SIOCGIFFLAGS / SIOCSIFFLAGS, IFF_UP).
with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
    request = struct.pack("16sH", b"lo", 0)
    flags = struct.unpack("16sH", fcntl.ioctl(s, 0x8913, request))[1]
    fcntl.ioctl(s, 0x8914, struct.pack("16sH", b"lo", flags | 0x1))
interfaces = [name for _, name in socket.if_nameindex()]
assert interfaces == ["lo"], interfaces

os.environ["RAY_USAGE_STATS_ENABLED"] = "0"  # no report home
import ray
from nsb import experiment, sweep

out, duration, axes = sys.argv[1], float(sys.argv[2]), json.loads(sys.argv[3])
ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1",
         object_store_memory=100 * 1024 * 1024, log_to_driver=False)
try:
    rows = sweep.sweep(sweep.grid(axes), out, experiment.Config(duration=duration, compare_books=False), ray=True)
finally:
    ray.shutdown()
print(json.dumps({"rows": len(rows), "interfaces": interfaces}))
"""


def test_ray_sweep_equals_local_sweep(tmp_path: Path) -> None:
    unshare = shutil.which("unshare")
    if unshare is None:
        pytest.skip("no `unshare` (util-linux): cannot confine Ray to a loopback-only namespace")
    probe = subprocess.run([unshare, "-rn", "true"], capture_output=True, text=True, check=False)
    if probe.returncode != 0:
        pytest.skip(f"the kernel refuses an unprivileged network namespace: {probe.stderr.strip()}")

    local = sweep.sweep(
        sweep.grid(AXES), tmp_path / "local", experiment.Config(duration=DURATION, compare_books=False), workers=2
    )

    child = subprocess.run(
        [unshare, "-rn", sys.executable, "-c", CHILD, str(tmp_path / "ray"), str(DURATION), json.dumps(AXES)],
        capture_output=True, text=True, check=False, timeout=600, cwd=tmp_path,
    )  # fmt: skip
    assert child.returncode == 0, child.stderr[-4000:]
    report = json.loads(child.stdout.strip().splitlines()[-1])
    assert report == {"rows": 4, "interfaces": ["lo"]}

    remote = sweep.read_table(tmp_path / "ray" / sweep.TABLE)
    key = lambda row: row["point"]  # noqa: E731 (Ray finishes the points in any order)
    assert len(local) == len(remote) == 4
    assert sorted(remote, key=key) == sorted(local, key=key)
