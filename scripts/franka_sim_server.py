"""Runs franka-sim (a MuJoCo server of the Franka protocol, FCI v10, FR3) for the daemon tests.

Bound to 127.0.0.1 only: the TCP listener through ``FrankaSimServer(host="127.0.0.1")`` and the
UDP state socket, which franka-sim leaves unbound (the kernel would bind it to every address on
its first send), bound here to 127.0.0.1 too. Never use franka-sim's CLI, which binds 0.0.0.0.

The physics model is generated: a meshless MJCF compiled by MuJoCo from the FR3 URDF that
franka-sim ships (and serves to clients), with ``--armature`` and ``--damping`` on the seven
joints (without them the idle hold chatters). The simulated hand is a force on the last link,
applied in the simulation for ``--push-duration`` s starting ``--push-start`` s after the
torque control starts; the controller only sees it through its observer.

Prints ``READY <port>`` once the server listens and the physics is initialised. Exits by itself
after ``--max-seconds`` (a bound for tests; stop it by its PID before that).
"""

from __future__ import annotations

import argparse
import logging
import os
import re
import socket as _socket
import sys
import tempfile
import threading
import time
from pathlib import Path
from xml.etree import ElementTree

import numpy as np


def fr3_urdf() -> Path:
    """The FR3 URDF franka-sim ships (and serves with GetRobotModel)."""
    import franka_sim

    return Path(franka_sim.__file__).resolve().parent / "models" / "fr3.urdf"


def meshless_mjcf(urdf: Path, out: Path, armature: float, damping: float) -> Path:
    """Compiles ``urdf`` without its meshes into an MJCF at ``out``; joints get ``armature`` and
    ``damping``."""
    import mujoco

    text = urdf.read_text()
    # Meshes are `package://` paths to files nobody has here; the inertias carry the dynamics.
    text = re.sub(r"<visual\b.*?</visual>", "", text, flags=re.S)
    text = re.sub(r"<collision\b.*?</collision>", "", text, flags=re.S)
    model = mujoco.MjModel.from_xml_string(text)
    out.parent.mkdir(parents=True, exist_ok=True)
    mujoco.mj_saveLastXML(str(out), model)
    tree = ElementTree.parse(out)
    for joint in tree.getroot().iter("joint"):
        joint.set("armature", repr(armature))
        joint.set("damping", repr(damping))
    tree.write(out)
    return out


class _LoopbackSockets:
    """The `socket` module as franka-sim's state stream sees it: UDP sockets bound to 127.0.0.1."""

    def __getattr__(self, name):
        return getattr(_socket, name)

    @staticmethod
    def socket(family=_socket.AF_INET, type=_socket.SOCK_STREAM, *args, **kwargs):
        sock = _socket.socket(family, type, *args, **kwargs)
        if family == _socket.AF_INET and type == _socket.SOCK_DGRAM:
            sock.bind(("127.0.0.1", 0))
        return sock


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--port", type=int, default=1337)
    parser.add_argument("--workdir", type=Path, default=None, help="where the MJCF is written")
    parser.add_argument("--armature", type=float, default=0.2)
    parser.add_argument("--damping", type=float, default=0.2)
    parser.add_argument("--push-force", type=float, nargs=3, default=[0.0, 0.0, 0.0], metavar=("FX", "FY", "FZ"))
    parser.add_argument("--push-start", type=float, default=1.0)
    parser.add_argument("--push-duration", type=float, default=1.0)
    parser.add_argument("--max-seconds", type=float, default=120.0)
    args = parser.parse_args()

    logging.basicConfig(level=logging.WARNING, format="franka-sim: %(levelname)s %(name)s: %(message)s")
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="franka-sim-"))
    mjcf = meshless_mjcf(fr3_urdf(), workdir / "fr3_meshless.xml", args.armature, args.damping)
    os.environ["FR3_MJCF"] = str(mjcf)

    import mujoco
    from franka_sim import FrankaSimServer
    from franka_sim.control_modes import ControlMode
    from franka_sim.mujoco_franka_sim import MujocoFrankaSim
    from franka_sim.server import state_stream

    state_stream.socket = _LoopbackSockets()

    push = np.array(args.push_force, dtype=float)

    class PushedFR3(MujocoFrankaSim):
        """The FR3 with a hand pushing its last link, timed from the start of torque control."""

        torque_start: float | None = None

        def set_control_mode(self, mode):
            super().set_control_mode(mode)
            if mode == ControlMode.TORQUE and self.torque_start is None:
                self.torque_start = float(self.data.time)
                print(f"franka-sim: torque control started at t={self.torque_start:.3f} s", flush=True)

        def _apply_control(self):
            super()._apply_control()
            body = self.ee_body_id
            self.data.xfrc_applied[body, :] = 0.0
            if self.torque_start is not None:
                t = float(self.data.time) - self.torque_start
                if args.push_start <= t < args.push_start + args.push_duration:
                    self.data.xfrc_applied[body, :3] = push

    sim = PushedFR3(enable_vis=False, model_path=str(mjcf))
    server = FrankaSimServer(
        host="127.0.0.1",
        port=args.port,
        physics_sim=sim,
        enable_gripper=False,
        urdf_path=str(fr3_urdf()),
        enforce_comm_constraints=True,
        enforce_motion_limits=True,
    )

    def announce():
        while not (server.server_socket is not None and sim.data is not None and sim.running):
            time.sleep(0.01)
        print(f"READY {args.port} (mujoco {mujoco.__version__}, model {mjcf.name})", flush=True)

    threading.Thread(target=announce, daemon=True).start()
    threading.Timer(args.max_seconds, lambda: os._exit(3)).start()
    try:
        server.start()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
