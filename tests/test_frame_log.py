"""bridge.frame_log: raw frames in candump, ASC and BLF logs that python-can's readers (and CAN tools) read back."""

from __future__ import annotations

import can
import pytest

from bridge.frame_log import FrameLog

FRAMES = [(0.001 * i, 0x001 + 0x20 * (i % 2) + 8 * (i % 3 == 0), bytes((i + k) % 256 for k in range(i % 9)), i % 2 == 0)
          for i in range(50)]


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_frames_read_back_with_direction_id_and_data(tmp_path, suffix):
    path = tmp_path / f"can{suffix}"
    log = FrameLog(path, "can0")
    for t, arb, data, rx in FRAMES:
        log.write(can.Message(timestamp=1.7e9 + t, arbitration_id=arb, data=data, is_extended_id=False), rx=rx)
    log.close()
    back = list(can.LogReader(str(path), **({"relative_timestamp": False} if suffix == ".asc" else {})))
    assert log.frames == len(FRAMES) == len(back)
    assert [(m.arbitration_id, bytes(m.data)) for m in back] == [(arb, data) for _t, arb, data, _rx in FRAMES]
    assert [m.timestamp for m in back] == pytest.approx([1.7e9 + t for t, *_ in FRAMES], abs=1e-5)
    if suffix != ".log":  # the candump format has no direction; ASC and BLF keep it
        assert [m.is_rx for m in back] == [rx for *_x, rx in FRAMES]
    else:
        assert path.read_text().splitlines()[0].split()[1] == "can0"  # `canplayer -I` maps interfaces by this name


def test_unknown_suffix_is_refused_and_a_failing_writer_closes_without_raising(tmp_path):
    with pytest.raises(ValueError):
        FrameLog(tmp_path / "can.xyz", "can0")
    log = FrameLog(tmp_path / "can.log", "can0")
    log._writer.file.close()  # the disk goes away under the writer
    log.write(can.Message(arbitration_id=1, data=b"\x00"), rx=True)
    assert log.failed and log.frames == 0
    log.write(can.Message(arbitration_id=2, data=b"\x00"), rx=True)  # closed: ignored, no exception
    log.close()
