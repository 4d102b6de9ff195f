"""`gimbal setup` and controller.bringup.setup on servos on a desk: what a joint's servo gets (every
item read back), and each refusal: another model, servos sharing an id, two candidates, a servo
that vanishes part way, nothing connected, bad options."""
from __future__ import annotations

import io

import pytest

from controller.bringup import BringupFault, choose_servo, scan_bus, setup_servo
from controller.config import load_rig
from controller.dynamixel import DynamixelBus, ServoError
from sim.clock import WallClock
from sim.desk import Desk
from sim.servo import IdealPlant, Servo

from .conftest import FallsSilentAfter, PressesCtrlC

EEPROM_ITEMS = ("ID", "Baud Rate", "Return Delay Time", "Drive Mode", "Operating Mode", "Protocol Type",
                "Homing Offset", "Max Position Limit", "Min Position Limit")


def eeprom(servo):
    return {name: servo.get(name) for name in EEPROM_ITEMS}


def lone(desk_bus, servo_id=1, baud_register=1, model="XM430-W350", protocol=2):
    s = Servo(servo_id, model, initial_ticks=1000)
    s.set("Baud Rate", baud_register)
    s.set("Protocol Type", protocol)
    return desk_bus(Desk(["servo"], [s], IdealPlant([s]), WallClock(), connect=("servo",))), s


def test_setup_gives_a_factory_servo_what_its_joint_needs(rig_copy, factory_desk, gimbal):
    path = rig_copy()
    d = factory_desk(path, connect=("pitch",))
    run = gimbal("--config", path, "--port", d.port, "--json", "setup", "--joint", "pitch", "--yes", "--bauds", "57600")
    assert run.code == 0, run.err
    pitch = d.desk.servos[2]
    assert eeprom(pitch) == {"ID": 3, "Baud Rate": 3, "Return Delay Time": 0, "Drive Mode": 0, "Operating Mode": 3,
                             "Protocol Type": 2, "Homing Offset": 0, "Max Position Limit": 3584,
                             "Min Position Limit": 1536}
    (joint,) = run.json["joints"]
    assert joint["found"] == {"id": 1, "baudrate": 57600, "protocol": 2, "model": "XM430-W350", "firmware": 52}
    assert {s["item"]: (s["before"], s["after"]) for s in joint["steps"]}["ID"] == (1, 3)
    assert pitch.get("Torque Enable") == 0
    # run again on the servo now in place: it is found at its new id and speed, nothing changes
    again = gimbal("--config", path, "--port", d.port, "--json", "setup", "--joint", "pitch", "--yes", "--bauds", "57600")
    assert again.code == 0, again.err
    assert again.json["joints"][0]["found"]["baudrate"] == 1_000_000
    assert all(s["before"] == s["after"] for s in again.json["joints"][0]["steps"])


def test_servos_already_set_up_stay_connected_and_untouched(rig_copy, factory_desk, gimbal):
    path = rig_copy()
    d = factory_desk(path, connect=("yaw",))
    assert gimbal("--config", path, "--port", d.port, "setup", "--joint", "yaw", "--yes", "--bauds", "57600").code == 0
    yaw = eeprom(d.desk.servos[0])
    d.desk.connect("roll")
    run = gimbal("--config", path, "--port", d.port, "setup", "--joint", "roll", "--yes", "--bauds", "57600")
    assert run.code == 0, run.err
    assert eeprom(d.desk.servos[0]) == yaw and yaw["Operating Mode"] == 4
    assert (d.desk.servos[1].get("ID"), d.desk.servos[1].get("Baud Rate")) == (2, 3)


def test_a_servo_with_torque_on_is_set_up_and_left_holding(rig_copy, desk_bus, gimbal):
    path = rig_copy()
    d, s = lone(desk_bus, baud_register=3)
    with DynamixelBus(d.port, 1_000_000, timeout_ms=250) as bus:
        bus.write(1, "Torque Enable", 1)
        with pytest.raises(ServoError, match="Access Error"):      # EEPROM is locked meanwhile
            bus.write(1, "Operating Mode", 4)
    run = gimbal("--config", path, "--port", d.port, "setup", "--joint", "yaw", "--yes", "--bauds", "1M")
    assert run.code == 0, run.err
    assert s.get("Operating Mode") == 4 and s.get("Torque Enable") == 1
    assert "yaw: torque back on, as it was" in run.out


def test_a_servo_at_status_return_level_0_is_set_up(rig_copy, desk_bus, gimbal):
    path = rig_copy()
    d, s = lone(desk_bus, servo_id=4, baud_register=2)
    s.set("Status Return Level", 0)                                  # answers pings only
    run = gimbal("--config", path, "--port", d.port, "setup", "--joint", "roll", "--yes", "--bauds", "115200")
    assert run.code == 0, run.err
    assert (s.get("ID"), s.get("Baud Rate"), s.get("Status Return Level")) == (2, 3, 2)


def test_a_protocol_1_servo_is_switched_to_protocol_2(rig_copy, desk_process, gimbal):
    path = rig_copy()
    desk = desk_process("--servo", "XM430-W350", "--id", "9", "--baudrate", "115200", "--protocol", "1")
    run = gimbal("--config", path, "--port", desk.port, "setup", "--joint", "yaw", "--yes", "--bauds", "115200",
                 "--ids", "7-10")
    assert run.code == 0, run.err
    assert "found ID 9 at 115200 bit/s, Protocol 1.0: XM430-W350" in run.out
    with DynamixelBus(desk.port, 1_000_000, timeout_ms=250) as bus:
        assert [bus.read(1, item) for item in ("Protocol Type", "ID", "Baud Rate", "Operating Mode")] == [2, 1, 3, 4]


def test_another_model_is_refused_and_nothing_written(rig_copy, desk_bus, gimbal):
    path = rig_copy()
    d, s = lone(desk_bus, model="XL430-W250")
    before = eeprom(s)
    run = gimbal("--config", path, "--port", d.port, "setup", "--joint", "yaw", "--yes", "--bauds", "57600")
    assert run.code == 2
    assert "the servo found is XL430-W250 (model 1060)" in run.err and "says XM430-W350 (model 1020)" in run.err
    assert len(run.errors) == 1 and eeprom(s) == before


def test_servos_sharing_an_id_are_refused_and_nothing_written(rig_copy, factory_desk, gimbal):
    path = rig_copy()
    d = factory_desk(path, connect=("roll", "pitch"))
    before = [eeprom(s) for s in d.desk.servos]
    run = gimbal("--config", path, "--port", d.port, "setup", "--joint", "roll", "--yes", "--bauds", "57600")
    assert run.code == 2
    assert "replies collided at 57600 bit/s (Protocol 2.0): two or more servos answer as one id" in run.err
    assert "connect roll's servo alone" in run.err
    assert [eeprom(s) for s in d.desk.servos] == before


def test_two_candidates_are_refused(rig_copy, desk_bus, gimbal):
    path = rig_copy()
    a, b = Servo(1, initial_ticks=0), Servo(9, initial_ticks=0)
    b.set("Baud Rate", 2)
    d = desk_bus(Desk(["a", "b"], [a, b], IdealPlant([a, b]), WallClock(), connect=("all",)))
    run = gimbal("--config", path, "--port", d.port, "setup", "--joint", "yaw", "--yes", "--bauds", "57600,115200")
    assert run.code == 2
    assert "2 servos could be its servo: ID 1 at 57600 bit/s" in run.err and "ID 9 at 115200 bit/s" in run.err


def test_nothing_connected_is_a_fault(rig_copy, factory_desk, gimbal):
    path = rig_copy()
    d = factory_desk(path)
    run = gimbal("--config", path, "--port", d.port, "setup", "--joint", "yaw", "--yes", "--bauds", "57600",
                 "--protocol", "2")
    assert run.code == 1 and "joint 'yaw': no servo answers" in run.err


def test_a_servo_that_vanishes_part_way_is_a_fault_that_says_what_was_written(rig_copy, factory_desk):
    path = rig_copy()
    cfg = load_rig(path)
    d = factory_desk(path, connect=("yaw",))
    yaw = d.desk.servos[0]
    said = []

    def say(text):                       # the cable comes loose right after the mode is written
        said.append(text)
        if text.startswith("Operating Mode"):
            d.desk.disconnect("yaw")

    with DynamixelBus(d.port, 57600, timeout_ms=cfg.bus.timeout_ms, retries=1) as bus:
        report = scan_bus(bus, (57600, 1_000_000), (2,))
        found = choose_servo(report, cfg, cfg.joints[0])
        with pytest.raises(BringupFault) as caught:
            setup_servo(bus, cfg, cfg.joints[0], found, say=say)
    assert caught.value.done == ("Operating Mode 4",)
    assert "run setup again (it finds the servo wherever it is now)" in str(caught.value)
    # each item whole: the mode written, the rest as shipped
    assert eeprom(yaw) == {"ID": 1, "Baud Rate": 1, "Return Delay Time": 250, "Drive Mode": 0, "Operating Mode": 4,
                           "Protocol Type": 2, "Homing Offset": 0, "Max Position Limit": 4095, "Min Position Limit": 0}


@pytest.mark.parametrize("argv, message", [
    (["setup", "--joint", "tilt", "--yes"], "--joint tilt: "),
    (["setup", "--joint", "yaw", "--joint", "yaw", "--yes"], "a joint is named twice"),
    (["setup", "--yes", "--bauds", "4.5M"], "dynamixel-sdk can set none of these speeds"),
    (["setup", "--joint", "yaw"], "stdin closed while waiting for Enter; give --yes"),
])
def test_bad_setup_input_is_one_line_and_exit_2(rig_copy, factory_desk, gimbal, argv, message):
    path = rig_copy()
    d = factory_desk(path)
    run = gimbal("--config", path, "--port", d.port, *argv)
    assert run.code == 2 and len(run.errors) == 1 and message in run.errors[0]


def test_a_config_at_4_5_mbit_cannot_be_set_up_from_here(rig_copy, gimbal):
    path = rig_copy(replace={"baudrate = 1000000": "baudrate = 4500000"})
    run = gimbal("--config", path, "--port", "/dev/null", "setup", "--yes")
    assert run.code == 2 and "dynamixel-sdk cannot talk at this speed" in run.err


def test_a_config_whose_joints_share_an_id_is_refused(rig_copy, gimbal):
    path = rig_copy(replace={"servo_id = 2": "servo_id = 1"})
    run = gimbal("--config", path, "--port", "/dev/null", "setup", "--yes")
    assert run.code == 2 and len(run.errors) == 1
    assert "joints[1].servo_id: 1 is already used by joints[0]" in run.errors[0]


@pytest.mark.parametrize("stdin", [None, "closed"], ids=["stdin-absent", "stdin-closed-stream"])
def test_setup_with_stdin_closed_at_its_prompt_is_one_line_exit_2(rig_copy, factory_desk, gimbal, stdin):
    path = rig_copy()
    d = factory_desk(path, connect=("yaw",))
    if stdin == "closed":
        stdin = io.StringIO()
        stdin.close()
    run = gimbal("--config", path, "--port", d.port, "setup", "--joint", "yaw", stdin=stdin)
    assert run.code == 2 and len(run.errors) == 1, run.err
    assert "stdin closed while waiting for Enter; give --yes" in run.errors[0]
    assert d.desk.servos[0].get("ID") == 1 and d.desk.servos[0].get("Baud Rate") == 1     # still factory-new


def test_ids_with_protocol_2_only_is_refused_not_ignored(rig_copy, factory_desk, gimbal):
    # (--ids bounds only the Protocol 1.0 search: with --protocol 2 it was silently ignored)
    path = rig_copy()
    d = factory_desk(path, connect=("yaw",))
    run = gimbal("--config", path, "--port", d.port, "setup", "--joint", "yaw", "--yes", "--bauds", "57600",
                 "--protocol", "2", "--ids", "1-3")
    assert run.code == 2 and len(run.errors) == 1, run.err
    assert "--ids" in run.errors[0] and "--protocol 2" in run.errors[0]
    assert eeprom(d.desk.servos[0])["ID"] == 1 and eeprom(d.desk.servos[0])["Baud Rate"] == 1     # untouched



def test_ctrl_c_mid_setup_finishes_the_servo_then_stops(rig_copy, desk_bus, gimbal):
    # (Ctrl-C between two EEPROM writes left the servo half set up, at its old id and speed with
    # a new mode, and said only "interrupted")
    path = rig_copy()
    s = PressesCtrlC(1, "XM430-W350", initial_ticks=1000, item="Min Position Limit")
    s.set("Baud Rate", 1)
    d = desk_bus(Desk(["roll", "pitch"], [s], IdealPlant([s]), WallClock(), connect=("roll",)))
    s.armed = True
    run = gimbal("--config", path, "--port", d.port, "setup", "--joint", "roll", "--joint", "pitch", "--yes",
                 "--bauds", "57600", "--protocol", "2")
    assert run.code == 130, run.err
    assert not s.armed                                            # it was pressed, part way
    assert (s.get("ID"), s.get("Baud Rate"), s.get("Return Delay Time")) == (2, 3, 0)     # roll's, whole
    assert "interrupted: setting up roll's servo was finished first" in run.out
    assert "pitch: looking for its servo" not in run.out                                   # pitch not begun
    assert run.errors == ["gimbal: interrupted (Ctrl-C or SIGTERM)"]


class KeepsOldLimit(Servo):
    """A servo whose Max Position Limit does not take a write (it keeps the old value)."""

    def set(self, name, value):
        if name == "Max Position Limit" and getattr(self, "stuck", False):
            return
        super().set(name, value)


def test_a_write_that_does_not_read_back_names_the_joint(rig_copy, desk_bus, gimbal):
    # (the read-back failures of setup's items named the servo only, unlike its other failures)
    path = rig_copy()
    s = KeepsOldLimit(1, "XM430-W350", initial_ticks=1000)
    s.set("Baud Rate", 1)
    s.stuck = True
    d = desk_bus(Desk(["servo"], [s], IdealPlant([s]), WallClock(), connect=("servo",)))
    run = gimbal("--config", path, "--port", d.port, "setup", "--joint", "roll", "--yes", "--bauds", "57600",
                 "--protocol", "2")
    assert run.code == 1 and len(run.errors) == 1, run.err
    assert run.errors[0].startswith("gimbal: joint 'roll': servo 1: wrote Max Position Limit = 2560, it reads back 4095")
    assert "(written and verified before: Min Position Limit 1536" in run.errors[0]



def test_a_write_the_servo_took_but_never_confirmed_is_named_in_the_fault(rig_copy, desk_bus, gimbal):
    # (the line listed what was verified only: the limit the servo now held went unmentioned)
    path = rig_copy()
    s = FallsSilentAfter(1, "XM430-W350", initial_ticks=1000, item="Min Position Limit")
    s.set("Baud Rate", 1)
    d = desk_bus(Desk(["roll"], [s], IdealPlant([s]), WallClock(), connect=("roll",)))
    s.armed = True
    run = gimbal("--config", path, "--port", d.port, "setup", "--joint", "roll", "--yes", "--bauds", "57600",
                 "--protocol", "2")
    assert run.code == 1 and len(run.errors) == 1, run.err
    assert s.get("Min Position Limit") == 1536
    assert "joint 'roll': servo 1: read Min Position Limit: no status packet" in run.errors[0]
    assert "sent but not confirmed, so the servo may hold it: Min Position Limit 1536" in run.errors[0]
    assert "run setup again" in run.errors[0]


def test_a_servo_reporting_a_hardware_error_is_set_up_and_the_error_said(rig_copy, desk_bus, gimbal):
    # (setup said "every item read back" and nothing else: the servo's overload, which will refuse
    # torque at the first move, went unmentioned)
    path = rig_copy()
    d, s = lone(desk_bus)
    s.hardware_fault("overload")
    run = gimbal("--config", path, "--port", d.port, "setup", "--joint", "roll", "--yes", "--bauds", "57600",
                 "--protocol", "2")
    assert run.code == 0, run.err
    assert (s.get("ID"), s.get("Baud Rate")) == (2, 3)
    assert ("roll: WARNING: servo 2 reports hardware error overload: it will not take torque until you free the joint "
            "of the load beyond its output and reboot it") in run.out


def test_a_protocol_1_servo_at_id_253_gets_its_id_before_it_speaks_2(rig_copy, desk_bus, gimbal):
    # (253 is an id in Protocol 1.0 only: Protocol Type 2 was written first, then the 2.0 ping of
    # 253 was an internal error, and the servo was left speaking 2.0 at an id no 2.0 packet can reach)
    path = rig_copy()
    s = Servo(1, "XM430-W350", initial_ticks=1000)
    s.set("Baud Rate", 3)
    s.set("Protocol Type", 1)
    s.set("ID", 253)                                           # (Servo() itself takes 2.0 ids only)
    d = desk_bus(Desk(["servo"], [s], IdealPlant([s]), WallClock(), connect=("servo",)))
    run = gimbal("--config", path, "--port", d.port, "setup", "--joint", "roll", "--yes", "--bauds", "1M",
                 "--ids", "252-253")
    assert run.code == 0, run.err
    assert "found ID 253 at 1000000 bit/s, Protocol 1.0" in run.out and "ID 253 -> 2 (over Protocol 1.0)" in run.out
    assert [s.get(item) for item in ("ID", "Protocol Type", "Baud Rate", "Min Position Limit")] == [2, 2, 3, 1536]


def test_a_protocol_1_servo_is_found_beside_servos_already_set_up(rig_copy, factory_desk, desk_bus, gimbal):
    # (the Protocol 1.0 search ran only when no 2.0 servo at all answered: beside yaw, already set
    # up, roll's 1.0 servo was "no servo answers"; and at yaw's id and speed it would have become
    # a second 2.0 servo at ID 1, had the protocol been switched before the id)
    path = rig_copy()
    yaw = Servo(1, "XM430-W350", initial_ticks=1000)
    old = Servo(1, "XM430-W350", initial_ticks=1000)           # roll's, Protocol 1.0, at yaw's id and speed
    for servo, mode, protocol in ((yaw, 4, 2), (old, 3, 1)):
        for item, value in (("Baud Rate", 3), ("Operating Mode", mode), ("Return Delay Time", 0),
                            ("Protocol Type", protocol)):
            servo.set(item, value)
    d = desk_bus(Desk(["yaw", "roll"], [yaw, old], IdealPlant([yaw, old]), WallClock(), connect=("all",)))
    before = eeprom(yaw)
    run = gimbal("--config", path, "--port", d.port, "setup", "--joint", "roll", "--yes", "--bauds", "1M",
                 "--ids", "0-3")
    assert run.code == 0, run.err
    assert "found ID 1 at 1000000 bit/s, Protocol 1.0" in run.out
    assert [old.get(item) for item in ("ID", "Protocol Type", "Baud Rate", "Min Position Limit")] == [2, 2, 3, 1536]
    assert eeprom(yaw) == before                                  # the set-up servo untouched
