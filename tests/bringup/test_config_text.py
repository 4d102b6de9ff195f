"""Editing a rig config's text in place (controller.bringup.config_text): only the asked lines
change, comments and layout stay, the result parses to the intended values, and a file that
would not load, or that cannot be replaced, is left as it was; a symlink is kept and its target
edited."""
from __future__ import annotations

import difflib
import os
import tomllib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.bringup import ConfigEditError, check_writable, edit_joint_keys, write_joint_keys
from controller.config import ConfigError, load_rig


def changed_lines(old: str, new: str) -> list[str]:
    return [d for d in difflib.ndiff(old.splitlines(), new.splitlines()) if d[:1] in "+-"]


@pytest.fixture(scope="module")
def camera_text(project_root) -> str:
    return (project_root / "config" / "camera_gimbal.toml").read_text()


@settings(max_examples=60, deadline=None)
@given(st.integers(-1700, 1700), st.integers(512, 3583), st.integers(512, 2559), st.sampled_from([1, -1]))
def test_only_the_asked_lines_change_and_the_text_parses_as_asked(camera_text, yaw, roll, pitch, roll_sign):
    changes = {0: {"zero_ticks": yaw}, 1: {"zero_ticks": roll, "sign": roll_sign}, 2: {"zero_ticks": pitch}}
    new, report = edit_joint_keys(camera_text, changes)
    data, old = tomllib.loads(new), tomllib.loads(camera_text)
    for k, keys in changes.items():
        old["joints"][k].update(keys)
    assert data == old
    diff = changed_lines(camera_text, new)
    assert all(line[2:].lstrip().startswith(("zero_ticks =", "sign =")) for line in diff)
    assert len([c for c in report if c.old is not None]) == len(diff) // 2
    assert all(new.splitlines()[c.line - 1] == c.new for c in report)


def test_comments_and_spacing_on_an_edited_line_stay(camera_text):
    text = camera_text.replace("zero_ticks = 2048\nlimits_deg = [-45, 135]",
                               "zero_ticks   =  2048   # set by hand\nlimits_deg = [-45, 135]")
    new, report = edit_joint_keys(text, {2: {"zero_ticks": 1900}})
    assert "zero_ticks   =  1900   # set by hand" in new
    assert [(c.joint, c.key, c.old, c.new) for c in report] == [
        ("pitch", "zero_ticks", "zero_ticks   =  2048   # set by hand", "zero_ticks   =  1900   # set by hand")]


def test_a_missing_key_gets_its_own_line_after_a_neighbour(camera_text):
    text = camera_text.replace("sign = 1\nzero_ticks = 2048\nlimits_deg = [-45, 45]", "sign = 1\nlimits_deg = [-45, 45]")
    new, report = edit_joint_keys(text, {1: {"zero_ticks": 1324}})
    assert "sign = 1\nzero_ticks = 1324\nlimits_deg = [-45, 45]" in new
    assert report[0].old is None and new.splitlines()[report[0].line - 1] == "zero_ticks = 1324"


def test_keys_already_at_their_value_are_not_touched(camera_text):
    new, report = edit_joint_keys(camera_text, {0: {"zero_ticks": 2048, "sign": 1}})
    assert new == camera_text and report == []


def test_windows_line_endings_are_kept(camera_text):
    text = camera_text.replace("\n", "\r\n")
    new, _ = edit_joint_keys(text, {0: {"zero_ticks": 100}})
    assert "zero_ticks = 100\r\n" in new and new.count("\r\n") == text.count("\r\n")


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace("zero_ticks = 2048\nlimits_deg = [-45, 135]", "zero_ticks = 0x800\nlimits_deg = [-45, 135]"),
     "not written as one plain"),
    (lambda t: t.split("[[joints]]")[0] + 'joints = [{name = "a"}, {name = "b"}, {name = "c"}]\n',
     "must be written as [[joints]] tables"),
])
def test_configs_that_cannot_be_edited_in_place_are_refused(camera_text, edit, message):
    with pytest.raises(ConfigEditError, match=message.replace("[", r"\[").replace("]", r"\]")):
        edit_joint_keys(edit(camera_text), {2: {"zero_ticks": 1}})


def test_writing_keeps_the_file_mode_and_checks_it_loads(rig_copy):
    path = rig_copy()
    os.chmod(path, 0o640)
    report = write_joint_keys(path, {0: {"zero_ticks": 3000}})
    assert [c.new for c in report] == ["zero_ticks = 3000"]
    assert load_rig(path).joints[0].zero_ticks == 3000
    assert os.stat(path).st_mode & 0o777 == 0o640


def test_a_file_that_would_not_load_is_left_as_it_was(rig_copy):
    path = rig_copy()
    before = path.read_text()
    with pytest.raises(ConfigError, match="outside position mode's 0..4095"):
        write_joint_keys(path, {1: {"zero_ticks": 100}})         # roll's +-45 deg about 100 wraps
    assert path.read_text() == before
    assert [p.name for p in path.parent.iterdir()] == [path.name]   # no temporary file left


def test_a_file_in_a_folder_that_cannot_be_written_is_one_line_and_left_as_it_was(rig_copy, unwritable_folder):
    path = rig_copy()
    before = path.read_text()
    path = unwritable_folder(path)
    with pytest.raises(ConfigEditError) as caught:
        check_writable(path)
    assert str(path) in str(caught.value) and "nothing written" in str(caught.value)
    with pytest.raises(ConfigEditError) as caught:               # not a PermissionError from mkstemp
        write_joint_keys(path, {0: {"zero_ticks": 3000}})
    assert str(caught.value).startswith(f"{path}: cannot write (") and "the file is unchanged" in str(caught.value)
    assert "\n" not in str(caught.value)
    assert path.read_text() == before
    assert [p.name for p in path.parent.iterdir()] == [path.name]


def test_a_symlinked_config_keeps_its_link_and_its_target_is_edited(rig_copy):
    real = rig_copy()
    (real.parent / "rigs").mkdir()
    real = real.rename(real.parent / "rigs" / real.name)
    link = real.parent.parent / "my_gimbal.toml"
    link.symlink_to(os.path.join("rigs", real.name))              # relative, as `ln -s` makes them
    assert check_writable(link) == real
    report = write_joint_keys(link, {0: {"zero_ticks": 3000}})
    assert [c.new for c in report] == ["zero_ticks = 3000"]
    assert link.is_symlink() and os.readlink(link) == os.path.join("rigs", real.name)
    assert load_rig(real).joints[0].zero_ticks == 3000 and load_rig(link).joints[0].zero_ticks == 3000
    assert sorted(p.name for p in real.parent.iterdir()) == [real.name]      # no temporary file left


def test_writing_keeps_the_files_owner_and_group(rig_copy):
    # (the edit's new file was the writer's: `sudo gimbal calibrate --write`, for the serial
    # port's permissions, left the user's config owned by root)
    path = rig_copy()
    if os.geteuid() == 0:                       # root can give the file to someone else first
        os.chown(path, 4321, 4322)
    else:                                       # another user can give it another group of theirs
        others = [g for g in os.getgroups() if g != os.getegid()]
        assert others, "this test needs root, or a user in two groups: the file's owner must differ from the writer"
        os.chown(path, -1, others[0])
    owner = os.stat(path).st_uid, os.stat(path).st_gid
    assert owner != (os.geteuid(), os.getegid())        # (else the check below could not fail)
    write_joint_keys(path, {0: {"zero_ticks": 3000}})
    assert load_rig(path).joints[0].zero_ticks == 3000
    assert (os.stat(path).st_uid, os.stat(path).st_gid) == owner
