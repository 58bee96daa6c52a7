"""The odometry state file: what a restarted localization resumes from (stack.odometry_store, TickOdometry.resume)."""

from __future__ import annotations

import struct

from stack.core.diff_drive import DiffDrive
from stack.core.odometry import OdometryState, TickOdometry
from stack.odometry_store import MAGIC, SIZE, OdometryStore


def test_the_newest_state_written_is_read_back_by_a_new_store(tmp_path):
    path = tmp_path / "odometry.state"
    store = OdometryStore(path)
    assert store.load() is None
    for k in range(5):
        store.write(OdometryState(100.0 + k, 1.0 * k, -2.0, 0.5, 1000 + k, -(2**31)))
    store.close()  # a killed process closes nothing, but its pages stay written: the same bytes
    again = OdometryStore(path)
    assert again.load() == OdometryState(104.0, 4.0, -2.0, 0.5, 1004, -(2**31))
    again.write(OdometryState(105.0, 5.0, 0.0, 0.0, 1, 2))  # and goes on writing after it
    assert OdometryStore(path).load() == OdometryState(105.0, 5.0, 0.0, 0.0, 1, 2)


def test_a_write_cut_short_leaves_the_other_slot(tmp_path):
    path = tmp_path / "odometry.state"
    store = OdometryStore(path)
    store.write(OdometryState(1.0, 1.0, 1.0, 1.0, 1, 1))
    store.write(OdometryState(2.0, 2.0, 2.0, 2.0, 2, 2))
    store.close()
    raw = bytearray(path.read_bytes())
    slot = struct.calcsize("<Q4d2qQ")
    newest = len(MAGIC) + (2 % 2) * slot  # seq 2 sits in slot 0
    raw[newest + slot - 8:newest + slot] = b"\xff" * 8  # the trailing sequence number never written
    path.write_bytes(bytes(raw))
    assert OdometryStore(path).load() == OdometryState(1.0, 1.0, 1.0, 1.0, 1, 1)


def test_a_file_that_is_not_a_state_file_starts_empty(tmp_path):
    path = tmp_path / "odometry.state"
    path.write_bytes(b"something else entirely")
    assert OdometryStore(path).load() is None
    assert path.stat().st_size == SIZE


def test_resuming_goes_on_as_if_the_integrator_had_never_stopped():
    drive = DiffDrive(0.05, 0.3)
    whole = TickOdometry(drive, 4096.0)
    first = TickOdometry(drive, 4096.0)
    counts = [(0, 0), (300, 250), (700, 400), (900, 1200), (1500, 1700)]
    for k, (left, right) in enumerate(counts[:3]):
        whole.update(left, right, 10.0 + k)
        first.update(left, right, 10.0 + k)
    state = first.snapshot()
    assert state is not None
    second = TickOdometry(drive, 4096.0)  # the restarted process
    second.resume(state)
    for k, (left, right) in enumerate(counts[3:], start=3):
        whole.update(left, right, 10.0 + k)
        second.update(left, right, 10.0 + k)
    assert second.pose == whole.pose and second.stamp == whole.stamp
