"""tests.support.vcan_vm's pure parts: the initramfs archive, module dependency order, vmlinux extraction, the job
script, and the choice between native vcan and the VM."""

from __future__ import annotations

import fcntl
import lzma
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support import vcan_vm
from tests.support.vcan_vm import VmError, _cpio, _job_script, extract_vmlinux, module_order


def test_cpio_archive_lists_and_extracts_with_busybox(tmp_path):
    if shutil.which("busybox") is None:  # asked at run time: tests/test_vcan.py, earlier, installs it with the VM
        pytest.skip("no busybox to list the archive with (the VM tooling installs busybox-static)")
    archive = _cpio([("bin", 0o040755, b""), ("bin/tool", 0o100755, b"#!/bin/sh\necho hi\n"),
                     ("init", 0o100755, b"x" * 1001)])
    (tmp_path / "a.cpio").write_bytes(archive)
    listed = subprocess.run(["busybox", "cpio", "-t"], input=archive, capture_output=True, check=True).stdout
    assert listed.decode().split() == ["bin", "bin/tool", "init"]
    out = tmp_path / "x"
    out.mkdir()
    subprocess.run(["busybox", "cpio", "-id"], input=archive, cwd=out, capture_output=True, check=True)
    assert (out / "bin" / "tool").read_bytes() == b"#!/bin/sh\necho hi\n" and (out / "init").stat().st_size == 1001
    assert (out / "bin" / "tool").stat().st_mode & 0o777 == 0o755


def fake_module(root: Path, rel: str, depends: str) -> None:
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"\x7fELF...\x00license=GPL\x00depends=" + depends.encode() + b"\x00vermagic=6.1\x00")


def test_module_order_puts_dependencies_first_and_skips_builtins(tmp_path):
    fake_module(tmp_path, "kernel/net/can/can-raw.ko", "can")
    fake_module(tmp_path, "kernel/net/can/can.ko", "")
    fake_module(tmp_path, "kernel/drivers/net/can/vcan.ko", "")
    fake_module(tmp_path, "kernel/net/9p/9pnet_virtio.ko", "9pnet,virtio_ring,virtio")
    fake_module(tmp_path, "kernel/net/9p/9pnet.ko", "")
    (tmp_path / "modules.builtin").write_text("kernel/drivers/virtio/virtio.ko\nkernel/drivers/virtio/virtio_ring.ko\n")
    names = [p.name for p in module_order(tmp_path, ["can-raw", "vcan", "9pnet_virtio"])]
    assert names == ["can.ko", "can-raw.ko", "vcan.ko", "9pnet.ko", "9pnet_virtio.ko"]
    with pytest.raises(VmError, match="not found"):
        module_order(tmp_path, ["no_such_module"])


def test_vmlinux_is_taken_out_of_the_xz_stream_of_a_bzimage():
    elf = b"\x7fELF" + bytes(range(256)) * 40
    bzimage = b"MZ setup code " * 50 + lzma.compress(elf, format=lzma.FORMAT_XZ) + b"\x00trailer"
    assert extract_vmlinux(bzimage) == elf
    with pytest.raises(VmError, match="no xz stream"):
        extract_vmlinux(b"MZ nothing here")


def test_job_script_keeps_environment_quoting_directory_and_command():
    script = _job_script(["python", "-c", "print('a b')"], Path("/work/x y"), {"A": "it's", "PWD": "/nope",
                                                                              "BAD-NAME": "z"})
    assert "export A='it'\"'\"'s'" in script and "PWD" not in script and "BAD-NAME" not in script
    assert "ip link add dev vcan0 type vcan && ip link set vcan0 up" in script
    assert "export TRUNDLE_VCAN_VM_ACCEL=" in script  # tests/vcan skip their realtime tests under tcg
    assert f"cd {shlex.quote('/work/x y')}" in script
    assert script.rstrip().endswith(shlex.join(["python", "-c", "print('a b')"]))


def test_mode_choice_prefers_native_and_says_why(monkeypatch):
    monkeypatch.setattr(vcan_vm, "native_vcan_problem", lambda: None)
    assert vcan_vm.choose_mode("auto")[0] == "native"
    monkeypatch.setattr(vcan_vm, "native_vcan_problem", lambda: "no SocketCAN")
    monkeypatch.setattr(vcan_vm, "vm_problem", lambda: None)
    monkeypatch.setattr(vcan_vm, "kvm_usable", lambda: False)
    mode, why = vcan_vm.choose_mode("auto")
    assert mode == "vm" and "no SocketCAN" in why and "TCG" in why
    with pytest.raises(VmError, match="native vcan requested"):
        vcan_vm.choose_mode("native")
    monkeypatch.setattr(vcan_vm, "vm_problem", lambda: "missing qemu-system-x86")
    with pytest.raises(VmError, match="missing qemu"):
        vcan_vm.choose_mode("auto")


def vm(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "tests.support.vcan_vm", "--mode", "vm", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=Path(__file__).resolve().parents[1])


def qemu_processes() -> list[str]:
    return [p.name for p in Path("/proc").iterdir() if p.name.isdigit() and _cmdline(p).startswith("qemu-system")]


def _cmdline(p: Path) -> str:
    try:
        return Path(p, "cmdline").read_bytes().split(b"\0")[0].decode(errors="replace").rsplit("/", 1)[-1]
    except OSError:
        return ""


@pytest.mark.e2e
@pytest.mark.skipif(vcan_vm.vm_problem() is not None, reason=f"no VM here: {vcan_vm.vm_problem()}")
def test_one_build_at_a_time_holds_the_cache_lock_and_auto_build_skips_where_vcan_is_native(tmp_path, monkeypatch,
                                                                                             capsys):
    # `make test` builds the VM in the background while the venv installs; the tests' own build() must then wait
    # for it (the lock), not fetch the same packages a second time beside it
    held: list[bool] = []

    def fake_build(cache: Path) -> vcan_vm.Image:
        with open(cache / ".lock", "w") as other:  # another open file: as another process would see the lock
            try:
                fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)
                held.append(False)
            except BlockingIOError:
                held.append(True)
        return vcan_vm.Image(cache / "vmlinux", cache / "initramfs.cpio", "linux-image-test")

    monkeypatch.setattr(vcan_vm, "_build", fake_build)
    image = vcan_vm.build(tmp_path / "cache")
    assert held == [True] and image.kernel == "linux-image-test"
    with open(tmp_path / "cache" / ".lock", "w") as after:
        fcntl.flock(after, fcntl.LOCK_EX | fcntl.LOCK_NB)  # released once built: this must not raise

    monkeypatch.setattr(vcan_vm, "native_vcan_problem", lambda: None)
    monkeypatch.setattr(vcan_vm, "build", lambda cache=None: pytest.fail("built a VM where vcan is native"))
    assert vcan_vm.main(["--build"]) == 0
    assert "no VM needed" in capsys.readouterr().out


def test_the_vm_returns_output_and_exit_code_and_has_vcan_up(tmp_path):
    marker = tmp_path / "written-by-the-guest"
    done = vm("--", "sh", "-c", f"cat /sys/class/net/vcan0/operstate /sys/class/net/vcan1/flags; echo err >&2; "
                                f"pwd > {marker}; exit 7")
    assert done.returncode == 7, done.stderr
    assert done.stdout.split()[0] in ("unknown", "up") and int(done.stdout.split()[1], 16) & 1  # both up
    assert "err" in done.stderr.splitlines()
    assert marker.read_text().strip() == str(Path(__file__).resolve().parents[1])  # the host's files, same cwd


@pytest.mark.e2e
@pytest.mark.skipif(vcan_vm.vm_problem() is not None, reason=f"no VM here: {vcan_vm.vm_problem()}")
def test_the_vm_is_powered_off_at_the_timeout():
    done = vm("--timeout", "8", "--", "sleep", "600")  # the VM boots in about 5 s: cut off in or after the boot
    assert done.returncode == vcan_vm.TIMEOUT_EXIT and "timed out after 8 s" in done.stderr
    assert qemu_processes() == []
