"""Fixtures of the bring-up tests: a copy of a bundled rig config to edit, a desk of servos on an
emulated bus (sim.desk + sim.emulator, line speeds checked), and `gimbal` run in-process."""
from __future__ import annotations

import io
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from controller.cli import main
from controller.config import load_rig
from sim.clock import WallClock
from sim.desk import Desk
from sim.emulator import Emulator
from sim.servo import Servo


# The emulator thread shares this process and a busy machine's CPU with the test: allow a status
# packet as long as the simulated rig does (controller.session.SIM_TIMEOUT_MS), not a U2D2's 20 ms.
TEST_TIMEOUT = {"timeout_ms = 20 ": "timeout_ms = 250"}


@pytest.fixture
def rig_copy(project_root, tmp_path):
    """copy(name="camera_gimbal", replace=None, timeout=True) -> path of an editable copy of a
    bundled config (its model path made absolute; each replacement old -> new text applied once;
    with ``timeout``, the bus timeout of TEST_TIMEOUT)."""
    def copy(name: str = "camera_gimbal", replace: dict | None = None, timeout: bool = True):
        text = (project_root / "config" / f"{name}.toml").read_text()
        text = text.replace(f'model = "models/{name}.xml"', f'model = "{project_root / "models" / (name + ".xml")}"')
        for old, new in {**(TEST_TIMEOUT if timeout else {}), **(replace or {})}.items():
            assert old in text, old
            text = text.replace(old, new, 1)
        path = tmp_path / f"{name}.toml"
        path.write_text(text)
        return path
    return copy


@pytest.fixture
def unwritable_folder():
    """lock(path) -> the config's path, now in a folder where no file beside it can be made (the
    file an edit is written to before it replaces the config), even by root: the folder locked
    (chattr +i; chmod 555 for another user; unlocked again after the test), or where neither
    holds, the file renamed to a name so long that no longer name fits the folder (the edit's
    file is named after it)."""
    locked = []

    def lock(path):
        path = Path(path)
        folder = path.parent
        if shutil.which("chattr") and subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode == 0:
            locked.append(("chattr", folder))
        elif os.geteuid() != 0:
            folder.chmod(0o555)
            locked.append(("chmod", folder))
        try:
            (folder / ".probe").touch(exist_ok=False)
        except OSError:
            return path
        (folder / ".probe").unlink()
        return path.rename(folder / ("x" * (os.pathconf(folder, "PC_NAME_MAX") - len(".toml")) + ".toml"))

    yield lock
    for how, folder in locked:
        if how == "chattr":
            subprocess.run(["chattr", "-i", str(folder)], capture_output=True)
        else:
            folder.chmod(0o755)


class DeskBus:
    """A desk bound to a running emulator: ``desk``, ``emulator``, ``port`` (the pty path)."""

    def __init__(self, desk: Desk):
        self.desk = desk
        self.emulator = Emulator([], desk.clock, plant=desk.plant, check_baud=True)
        self.port = self.emulator.start()
        desk.bind(self.emulator)

    def close(self):
        self.desk.close()
        self.emulator.stop()


@pytest.fixture
def desk_bus():
    """make(desk) -> DeskBus serving a sim.desk.Desk; all stopped after the test."""
    made = []

    def make(desk: Desk) -> DeskBus:
        made.append(DeskBus(desk))
        return made[-1]

    yield make
    for d in made:
        d.close()


@pytest.fixture
def factory_desk(desk_bus):
    """factory(config_path, **Desk.factory options) -> DeskBus of the config's servos, factory-new."""
    def factory(config_path, **options):
        return desk_bus(Desk.factory(load_rig(config_path), clock=WallClock(), **options))
    return factory


class Run:
    def __init__(self, code, out, err):
        self.code, self.out, self.err = code, out, err

    @property
    def errors(self) -> list[str]:
        """The error lines of stderr (prompts are there too)."""
        return [line for line in self.err.splitlines() if line.startswith("gimbal:")]

    @property
    def json(self) -> dict:
        return json.loads(self.out.strip().splitlines()[-1])


@pytest.fixture
def gimbal(capsys, monkeypatch):
    """gimbal(*argv, stdin="") -> Run(code, out, err): the `gimbal` command in this process;
    ``stdin`` is the text typed, or a file-like object."""
    def run(*argv, stdin="") -> Run:
        monkeypatch.setattr(sys, "stdin", io.StringIO(stdin) if isinstance(stdin, str) else stdin)
        code = main([str(a) for a in argv])
        captured = capsys.readouterr()
        return Run(code, captured.out, captured.err)
    return run


class DeskProcess:
    """`python -m sim.emulator` serving a desk in its own process: ``port``, ``command(line)``."""

    def __init__(self, project_root, args, log):
        self.proc = subprocess.Popen([sys.executable, "-m", "sim.emulator", *args], cwd=project_root, text=True,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log)
        self.port = self.proc.stdout.readline().strip()
        assert self.port.startswith("/dev/"), f"the desk did not start: {self.port!r}"

    def command(self, line: str) -> str:
        """Type ``line`` into the desk; its (one-line) answer."""
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        return self.proc.stdout.readline().strip()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.fixture
def desk_process(project_root, tmp_path):
    """start(*args) -> DeskProcess (python -m sim.emulator *args); stopped after the test."""
    started = []

    def start(*args) -> DeskProcess:
        log = open(tmp_path / f"desk{len(started)}.log", "w")
        started.append((DeskProcess(project_root, [str(a) for a in args], log), log))
        return started[-1][0]

    yield start
    for desk, log in started:
        desk.close()
        log.close()


class _ActsOnWrite(Servo):
    """A servo on the desk that does `act()` the moment ``item`` is written to it over the bus
    (once ``armed``)."""

    def __init__(self, *args, item: str, **kwargs):
        self.armed = False
        self.item_name = item
        super().__init__(*args, **kwargs)

    def set(self, name, value):
        super().set(name, value)
        if self.armed and name == self.item_name:
            self.armed = False
            self.act()

    def act(self) -> None:
        raise NotImplementedError


class PressesCtrlC(_ActsOnWrite):
    """The person at the desk presses Ctrl-C the moment ``item`` is written."""

    def act(self) -> None:
        os.kill(os.getpid(), signal.SIGINT)


class FallsSilentAfter(_ActsOnWrite):
    """It takes the write of ``item`` and then answers nothing but pings (its cable half out)."""

    def act(self) -> None:
        self.set("Status Return Level", 0)
