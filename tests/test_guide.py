"""``nsb guide``: hand-guiding the simulated arm (nsb.guide).

- Headless, a scripted 5 N pull on the hand along +y for 2 s moves the TCP along +y (the TCP
  path is recomputed from the logged joint angles with nsb's kinematics; without the pull the
  TCP stays within 1 mm), the MCAP log holds every step of the session, and the tank stays above
  zero. The plant has the Panda's joint friction by default (nsb.sim.friction), which the
  controller does not model: its observer reads the pull's joint torque minus the friction
  (``J_comᵀF − τ_f(q̇)``, from MuJoCo's body Jacobian and tests/test_friction.py's closed form),
  as on a real arm; with ``--no-friction`` it reads the pull itself (~5 N along +y at the TCP),
  although only the plant received it.
- Bad scripts are rejected with a message that names the pull.
- With the safety envelope off and the paper's books (the controller of spec §4 alone; the
  envelope, on by default, holds this pull), a 20 N pull on the wrist (15 N suffice without
  friction) drives joint 3 past ``velocity_limit_factor`` × its limit: the
  controller refuses the step, and the session stops the arm like a reflex (braked, no step
  taken, the log ends with the fault) instead of ending; after F9 the other controller holds the
  braked arm.
- In a real window under Xvfb (Debian's ``xvfb``, installed by scripts/test.sh): the viewer
  opens, renders the arm (the screen's pixels read back from Xvfb's framebuffer file, XWD
  format, differ from the empty screen over a large area) and closes by itself on
  ``--timeout``; the session's log and its pulls script are written.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest
from test_friction import oracle

import nsb
from nsb import cli, guide, sim

PULL = {
    "duration": 3.0,
    "pulls": [
        {"time": 0.5, "body": "panda_hand", "wrench": [0, 5, 0, 0, 0, 0]},
        {"time": 2.5, "body": "panda_hand", "wrench": [0, 0, 0, 0, 0, 0]},
    ],
}


def _guide(
    tmp_path: Path, script: dict, capsys: pytest.CaptureFixture[str], name: str, *extra: str
) -> tuple[dict, nsb.log.Log]:
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(script))
    log = tmp_path / f"{name}.mcap"
    assert cli.main(["guide", "--headless", "--script", str(path), "--log", str(log), *extra]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["logs"] == [str(log)]
    return summary, nsb.read_log(log)


def test_scripted_pull_moves_the_tcp(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    robot = nsb.Robot()
    summary, log = _guide(tmp_path, PULL, capsys, "pull")
    # The log records the whole session: 3 s at 1 kHz, complete, from nsb.guide.
    assert log.complete and len(log) == 3000 and summary["steps"] == 3000
    assert log.metadata["generator"] == "nsb.guide" and log.variant == "bypass"
    np.testing.assert_allclose(log.t, np.arange(3000) * 1e-3, atol=1e-9)
    # The TCP moved along the pull, from its pose when the pull began to when it ended.
    k0, k1 = 500, 2500
    p0 = robot.tcp_pose(log.q[k0])[0]
    p1 = robot.tcp_pose(log.q[k1])[0]
    d = p1 - p0
    assert d[1] > 0.05, d
    assert d[1] > 0.8 * np.linalg.norm(d), d
    # The controller only estimated the pull (the plant got it through xfrc_applied) and the
    # friction it does not model: mid-pull (1–2 s) its observer's external joint torque is, on
    # average, the pull's minus the friction (within 0.25 N·m: the arm accelerates, and the
    # observer has a finite bandwidth; observed 0.12 N·m off), and the friction is felt (the
    # pull alone is further off than that).
    pull, friction = _pull_and_friction_torques(log, "panda_hand", np.array([0.0, 5.0, 0.0]), 1000, 2000)
    observed = log.vector("external_torque")[1000:2000].mean(axis=0)
    assert np.max(np.abs(observed - (pull - friction))) < 0.25, (observed, pull - friction)
    assert np.max(np.abs(observed - pull)) > 0.25, (observed, pull)
    # The tank never empties.
    assert log.tank_energy.min() > 0.0 and summary["tank_min"] > 0.0
    # Without the pull the arm holds its TCP: within 1 mm on a frictionless arm; with friction
    # within 1 cm (4.8 mm measured): the null-space motion toward q_d rubs the joints, and the
    # observer reads that friction as a push (~0.04 N) that the admittance follows.
    for extra, bound in (((), 1e-2), (("--no-friction",), 1e-3)):
        _, still = _guide(tmp_path, {"duration": 3.0, "pulls": []}, capsys, "still", *extra)
        drift = robot.tcp_pose(still.q[k1])[0] - robot.tcp_pose(still.q[k0])[0]
        assert np.linalg.norm(drift) < bound, (extra, drift)


def _pull_and_friction_torques(
    log: nsb.log.Log, body: str, force: np.ndarray, k0: int, k1: int
) -> tuple[np.ndarray, np.ndarray]:
    """Mean over steps ``k0:k1`` of the joint torque of ``force`` at ``body``'s centre of mass
    (MuJoCo's ``mj_jacBodyCom`` at the logged q) and of the friction ``τ_f`` at the logged q̇."""
    model = sim.Plant().model
    data = mujoco.MjData(model)
    jac = np.zeros((3, model.nv))
    b = model.body(body).id
    pull, friction = [], []
    for k in range(k0, k1):
        data.qpos[:] = log.q[k]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_jacBodyCom(model, data, jac, None, b)
        pull.append(jac.T @ force)
        friction.append(oracle(list(log.dq[k])))
    return np.mean(pull, axis=0), np.mean(friction, axis=0)


def test_frictionless_observer_reads_the_pull(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Without friction the observer reads the pull itself: about 5 N along +y at the TCP
    mid-pull (within 1 N: the arm accelerates, and the observer has a finite bandwidth; observed
    ~0.7 N off)."""
    summary, log = _guide(tmp_path, PULL, capsys, "frictionless", "--no-friction")
    assert summary["friction"] is None and len(log) == 3000
    f = log.vector("external_wrench")[1000:2000, :3].mean(axis=0)
    assert np.linalg.norm(f - [0.0, 5.0, 0.0]) < 1.0, f


@pytest.mark.parametrize(
    "script, message",
    [
        ([{"time": 0.0, "body": "panda_hand", "wrench": [1, 2, 3]}], "pull 0"),
        ([{"time": -1.0, "wrench": [0, 0, 0, 0, 0, 0]}], "pull 0"),
        ([{"time": 0.0, "body": "no_such_body", "wrench": [0, 0, 0, 0, 0, 0]}], "no_such_body"),
    ],
)
def test_bad_script_is_rejected(tmp_path: Path, capsys: pytest.CaptureFixture[str], script: list, message: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(script))
    args = ["guide", "--headless", "--script", str(path), "--log", str(tmp_path / "x.mcap")]
    assert cli.main(args) == 2
    assert message in capsys.readouterr().err


def read_xwd(path: Path) -> np.ndarray:
    """The RGB pixels of an XWD image (Xvfb's -fbdir screen file: ZPixmap, 32 bits per pixel,
    little-endian BGRX)."""
    raw = path.read_bytes()
    header = np.frombuffer(raw[:100], dtype=">u4")
    header_size, width, height = int(header[0]), int(header[4]), int(header[5])
    bits_per_pixel, bytes_per_line, ncolors = int(header[11]), int(header[12]), int(header[19])
    assert bits_per_pixel == 32, bits_per_pixel
    start = header_size + 12 * ncolors
    rows = np.frombuffer(raw[start : start + bytes_per_line * height], dtype=np.uint8)
    pixels = rows.reshape(height, bytes_per_line)[:, : 4 * width].reshape(height, width, 4)
    return np.ascontiguousarray(pixels[..., [2, 1, 0]])


@pytest.fixture
def xvfb(tmp_path: Path):  # type: ignore[no-untyped-def]
    """A private Xvfb server (display chosen by Xvfb itself, no TCP), stopped by its PID."""
    exe = shutil.which("Xvfb")
    assert exe is not None, "Xvfb is missing: scripts/test.sh installs Debian's xvfb"
    fbdir = tmp_path / "fb"
    fbdir.mkdir()
    read, write = os.pipe()
    proc = subprocess.Popen(
        [exe, "-displayfd", str(write), "-screen", "0", "1280x800x24", "-fbdir", str(fbdir),
         "-nolisten", "tcp"],
        pass_fds=(write,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    os.close(write)
    try:
        with os.fdopen(read) as f:
            display = f.readline().strip()
        assert display, "Xvfb did not report its display"
        yield f":{display}", fbdir / "Xvfb_screen0"
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_guide_window_under_xvfb(tmp_path: Path, xvfb: tuple[str, Path]) -> None:
    display, screen = xvfb
    empty = read_xwd(screen)
    script = tmp_path / "pull.json"
    script.write_text(json.dumps(PULL))
    log = tmp_path / "window.mcap"
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}  # the viewer uses GLFW
    env["DISPLAY"] = display
    timeout = 6.0
    proc = subprocess.Popen(
        [sys.executable, "-m", "nsb", "guide", "--timeout", str(timeout), "--script", str(script),
         "--log", str(log)],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        # Screenshots while the window is up (keeping the last that shows it), until the
        # session closes the window by itself; bounded in case it never does.
        shot = None
        deadline = time.monotonic() + 120.0
        while proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.25)
            image = read_xwd(screen)
            if (np.abs(image.astype(int) - empty).max(axis=2) > 30).mean() > 0.1:
                shot = image
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert shot is not None, "the window never showed the arm"
    summary = json.loads(out)
    # The window closed by itself after the timeout, having stepped the controller.
    assert timeout <= summary["wall"] < timeout + 20, summary
    assert summary["steps"] > 100
    back = nsb.read_log(log)
    assert back.complete and len(back) == summary["steps"]
    assert json.loads(Path(summary["script"]).read_text())["pulls"][0]["wrench"][1] == 5.0
    # The window's content: the floor and the arm (light pixels of the shell) are there.
    changed = np.abs(shot.astype(int) - empty).max(axis=2) > 30
    assert changed.mean() > 0.1, changed.mean()
    assert (shot.min(axis=2) > 200).sum() > 500  # white shell of the arm


def test_keys_switch_and_reset_in_new_log_segments(tmp_path: Path) -> None:
    from nsb import guide

    session = guide.Session("bypass", log=tmp_path / "s.mcap")
    pulls = [guide.Pull(0.0, "panda_hand", (0.0, 5.0, 0.0, 0.0, 0.0, 0.0))]
    guide.run_script(session, pulls, 0.5)
    moved = session.plant.q.copy()
    assert session.key(guide.KEY_SWITCH) and session.variant == "constant"
    np.testing.assert_array_equal(session.plant.q, moved)  # the arm stays where it is
    guide.run_script(session, [], 0.3)
    assert session.key(guide.KEY_RESET) and session.variant == "constant"
    np.testing.assert_array_equal(session.plant.q, guide.Q0)
    assert not session.key(ord("A"))  # the viewer's own keys are left alone
    guide.run_script(session, [], 0.2)
    logs = session.close()
    assert [p.name for p in logs] == ["s.mcap", "s-1.mcap", "s-2.mcap"]
    parts = [nsb.read_log(p) for p in logs]
    assert [len(p) for p in parts] == [500, 300, 200]
    assert [p.variant for p in parts] == ["bypass", "constant", "constant"]
    assert [p.metadata["reason"] for p in parts] == ["start", "switch", "reset"]
    # MCAP log time is session time (each segment's start_time_ns is where it begins; read_log's
    # t counts from there): the segments follow each other on one time axis.
    starts = [p.metadata["start_time_ns"] * 1e-9 + float(p.t[0]) for p in parts]
    np.testing.assert_allclose(starts, [0.0, 0.5, 0.8], atol=1e-9)
    assert session.applied[0].wrench[1] == 5.0


HARD_PULL = {"duration": 3.0, "pulls": [{"time": 0.2, "body": "panda_link7", "wrench": [0, 20, 0, 0, 0, 0]}]}
RUNAWAY = {"envelope": "off", "books": "paper"}
"""The controller that lets HARD_PULL run away (the envelope, spec §8, would hold it)."""


def test_refused_step_stops_the_arm(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "hard.json"
    path.write_text(json.dumps(HARD_PULL))
    log_path = tmp_path / "hard.mcap"
    params = [arg for name, value in RUNAWAY.items() for arg in ("--param", f"{name}={value}")]
    assert cli.main(["guide", "--headless", "--script", str(path), "--log", str(log_path), *params]) == 1
    summary = json.loads(capsys.readouterr().out)
    # Refused about 1 s in (0.93 s measured), not at the end of the script.
    assert "velocity_limit_factor" in summary["fault"], summary
    assert 200 < summary["steps"] < 3000
    log = nsb.read_log(log_path)
    assert not log.complete and log.end_status == f"fault: {summary['fault']}"
    assert len(log) == summary["steps"]
    # With the default envelope the same pull is held: no fault, status 0.
    assert cli.main(["guide", "--headless", "--script", str(path), "--log", str(tmp_path / "held.mcap")]) == 0
    assert json.loads(capsys.readouterr().out)["fault"] is None


def test_after_a_fault_the_other_controller_holds_the_arm(tmp_path: Path) -> None:
    # Frictionless: the hold below is the controller's alone (with friction the switched
    # controller's null-space motion at the braked pose rubs the joints, and the TCP creeps
    # 3 cm in 1 s, as in test_scripted_pull_moves_the_tcp's hold).
    session = guide.Session("bypass", log=tmp_path / "s.mcap", friction=None, params=RUNAWAY)
    pulls = [guide.Pull(p["time"], p["body"], tuple(p["wrench"])) for p in HARD_PULL["pulls"]]
    summary = guide.run_script(session, pulls, 3.0)
    assert session.stopped is not None and session.faults == [session.stopped]
    assert summary["fault"] == session.stopped.message and session.stopped.variant == "bypass"
    # Braked: at rest where it was refused, and no step is taken while stopped.
    assert not np.any(session.plant.dq)
    t, q = session.time, session.plant.q.copy()
    assert session.step(100) == 0 and session.time == t
    np.testing.assert_array_equal(session.plant.q, q)
    assert "STOPPED" in session.overlay()[1]
    # F9: the other controller at the braked pose, a new segment; with the pull gone it holds.
    session.pull("panda_link7", np.zeros(6))
    assert session.key(guide.KEY_SWITCH)
    assert session.stopped is None and session.variant == "constant"
    p0 = session.plant.tcp_position.copy()
    assert session.step(1000) == 1000
    drift = session.plant.tcp_position - p0
    assert np.linalg.norm(drift) < 0.01, drift
    logs = session.close()
    assert len(logs) == 2 and nsb.read_log(logs[1]).complete and len(nsb.read_log(logs[1])) == 1000
