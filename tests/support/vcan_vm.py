"""Run a command where SocketCAN has vcan0 and vcan1: natively when this kernel has vcan, else in a small QEMU VM.

The test infrastructure behind tests/test_vcan.py and `make test-vcan`: CI's kernel, and this machine's, has no CAN.
Details: docs/testing.md#vcan_vm
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import lzma
import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

DESCRIPTION = """\
Run a command where SocketCAN has vcan0 and vcan1: natively when this kernel has vcan, else in a small QEMU VM.

    python -m tests.support.vcan_vm [--timeout S] [--mode auto|native|vm] -- COMMAND [ARG ...]
    python -m tests.support.vcan_vm --check          # say which mode would run, and why
    python -m tests.support.vcan_vm --build          # fetch and build the VM only (cached; with --mode auto, the
                                             # default, not where the kernel has vcan)

The command runs as root in the guest, on the host's files: what it writes is on the host. QEMU uses KVM when the
CPU offers real hardware virtualisation (vmx/svm and a usable /dev/kvm), software emulation (TCG) otherwise, where
Python runs about 12x slower: give tests rates the VM can keep. The VM is always powered off, at the latest by the
timeout (exit code 124), and killed with us on SIGINT/SIGTERM.

Exit code: the command's, 124 on timeout, 125 when the VM could not run it (the reason is printed).
Details: docs/testing.md#vcan_vm
"""

HOST_PACKAGES = {"qemu-system-x86_64": "qemu-system-x86", "busybox": "busybox-static", "candump": "can-utils"}
KERNEL_META = "linux-image-amd64"
MODULES = ["virtio", "virtio_ring", "virtio_pci", "virtio_console", "virtio-rng", "9pnet", "9pnet_virtio", "9p",
           "can", "can-raw", "can-bcm", "can-gw", "vcan", "vxcan"]
CHANNELS = ("vcan0", "vcan1")
RMEM_BYTES = 4 * 1024 * 1024
TIMEOUT_EXIT, VM_FAILED_EXIT = 124, 125
BUSYBOX = Path("/bin/busybox")


class VmError(RuntimeError):
    """The VM cannot be built or run here; the message says why and what to do."""


# ---- what this host offers --------------------------------------------------------------------------------------


def native_vcan_problem() -> str | None:
    """None when this kernel has SocketCAN and vcan0/vcan1 are up (or were just created); else why not."""
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except (OSError, AttributeError) as exc:
        return f"this kernel has no SocketCAN (socket(AF_CAN) fails: {exc})"
    missing = [c for c in CHANNELS if not Path(f"/sys/class/net/{c}").exists()]
    if missing and os.geteuid() == 0 and shutil.which("ip"):
        subprocess.run(["modprobe", "vcan"], capture_output=True)
        for c in missing:
            subprocess.run(["ip", "link", "add", "dev", c, "type", "vcan"], capture_output=True)
    for c in CHANNELS:
        if not Path(f"/sys/class/net/{c}").exists():
            return (f"{c} does not exist: `sudo modprobe vcan && sudo ip link add dev {c} type vcan && "
                    f"sudo ip link set {c} up`")
        if os.geteuid() == 0:
            subprocess.run(["ip", "link", "set", c, "up"], capture_output=True)
        state = Path(f"/sys/class/net/{c}/operstate").read_text().strip()
        flags = int(Path(f"/sys/class/net/{c}/flags").read_text(), 16)
        if not flags & 1:  # IFF_UP
            return f"{c} is down ({state}): `sudo ip link set {c} up`"
    return None


def kvm_usable() -> bool:
    """Real hardware virtualisation: a CPU flag for it and a /dev/kvm we may open (a /dev/kvm without vmx/svm, as
    with the kvm_pvm module some hosts have, makes a stock kernel die with an emulation failure)."""
    try:
        flags = next(line for line in Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("flags"))
    except (OSError, StopIteration):
        return False
    return bool({"vmx", "svm"} & set(flags.split())) and os.access("/dev/kvm", os.R_OK | os.W_OK)


def vm_problem() -> str | None:
    """None when the VM tooling can run here (packages present or installable); else why not."""
    if sys.platform != "linux" or os.uname().machine != "x86_64":
        return "the VM tooling needs an x86_64 Linux host"
    missing = [pkg for tool, pkg in HOST_PACKAGES.items() if shutil.which(tool) is None]
    if missing and not (os.geteuid() == 0 and shutil.which("apt-get")):
        return f"missing {', '.join(missing)}: `sudo apt-get install --no-install-recommends {' '.join(missing)}`"
    return None


def choose_mode(requested: str = "auto") -> tuple[str, str]:
    """("native" | "vm", why)."""
    native = native_vcan_problem()
    if requested == "native" or (requested == "auto" and native is None):
        if native is not None:
            raise VmError(f"native vcan requested, but {native}")
        return "native", "this kernel has vcan: running natively"
    vm = vm_problem()
    if vm is not None:
        raise VmError(f"no native vcan ({native}) and no VM: {vm}")
    accel = "KVM" if kvm_usable() else "software emulation (TCG; no usable hardware virtualisation)"
    return "vm", f"no native vcan ({native}): running in a QEMU VM with {accel}"


# ---- building the VM ---------------------------------------------------------------------------------------------


def cache_dir() -> Path:
    default = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "trundle" / "vcan-vm"
    return Path(os.environ.get("TRUNDLE_VM_CACHE", default))


def ensure_host_packages() -> None:
    missing = [pkg for tool, pkg in HOST_PACKAGES.items() if shutil.which(tool) is None]
    if not missing:
        return
    if os.geteuid() != 0 or not shutil.which("apt-get"):
        raise VmError(f"missing {', '.join(missing)}: `sudo apt-get install --no-install-recommends "
                      f"{' '.join(missing)}`")
    print(f"vcan-vm: installing {' '.join(missing)} (apt-get)", file=sys.stderr)
    cmd = ["apt-get", "install", "-y", "-q", "--no-install-recommends", *missing]
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    if subprocess.run(cmd, env=env, capture_output=True).returncode != 0:
        subprocess.run(["apt-get", "update", "-q"], env=env, capture_output=True)
        done = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if done.returncode != 0:
            raise VmError(f"apt-get install {' '.join(missing)} failed: {done.stderr.strip()[-500:]}")


def kernel_package() -> str:
    """The kernel image package behind linux-image-amd64 (package lists refreshed once if they do not know it)."""
    for attempt in range(2):
        out = subprocess.run(["apt-cache", "depends", KERNEL_META], capture_output=True, text=True)
        for line in out.stdout.splitlines():
            line = line.strip()
            if line.startswith("Depends:") and "linux-image-" in line:
                return line.split(":", 1)[1].strip()
        if attempt == 0 and os.geteuid() == 0:
            subprocess.run(["apt-get", "update", "-q"], capture_output=True,
                           env={**os.environ, "DEBIAN_FRONTEND": "noninteractive"})
    raise VmError(f"`apt-cache depends {KERNEL_META}` names no kernel image (as root, `apt-get update` first): "
                  f"{out.stderr.strip() or out.stdout.strip()}")


def extract_vmlinux(bzimage: bytes) -> bytes:
    """The ELF kernel inside a bzImage (Debian compresses it with xz)."""
    at = bzimage.find(b"\xfd7zXZ\x00")
    if at < 0:
        raise VmError("the kernel image holds no xz stream to extract vmlinux from")
    elf = lzma.LZMADecompressor().decompress(bzimage[at:])
    if not elf.startswith(b"\x7fELF"):
        raise VmError("the xz stream in the kernel image is not an ELF vmlinux")
    return elf


def module_depends(ko: Path) -> list[str]:
    """Names in the module's own `depends=` (its .modinfo section)."""
    data = ko.read_bytes()
    at = data.find(b"\x00depends=")
    if at < 0:
        return []
    value = data[at + len(b"\x00depends="): data.index(b"\x00", at + 1)].decode()
    return [d for d in value.split(",") if d]


def module_order(modules_root: Path, wanted: list[str]) -> list[Path]:
    """The .ko files of `wanted` and their dependencies, dependencies first; built-in ones are skipped."""
    index = {p.name.removesuffix(".ko").replace("-", "_"): p for p in modules_root.rglob("*.ko")}
    builtin = {Path(line).name.removesuffix(".ko").replace("-", "_")
               for line in (modules_root / "modules.builtin").read_text().split()}
    order: list[Path] = []
    seen: set[str] = set()

    def visit(name: str) -> None:
        key = name.replace("-", "_")
        if key in seen:
            return
        seen.add(key)
        if key in builtin:
            return
        if key not in index:
            raise VmError(f"kernel module {name} not found under {modules_root}")
        for dep in module_depends(index[key]):
            visit(dep)
        order.append(index[key])

    for name in wanted:
        visit(name)
    return order


INIT = r"""#!/bin/busybox sh
/bin/busybox --install -s /bin
export PATH=/bin
mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev
for m in $(cat /modules.order); do insmod /lib/modules/$m || echo "vcan-vm: insmod $m failed" > /dev/ttyS0; done
job=$(sed -n 's/.*trundle.job=\([^ ]*\).*/\1/p' /proc/cmdline)
mkdir -p /host
opts=trans=virtio,version=9p2000.L,msize=512000,cache=loose
mount -t 9p -o $opts hostroot /host || { echo "vcan-vm: 9p mount failed" > /dev/ttyS0; poweroff -f; }
mount -t proc proc /host/proc
mount -t sysfs sys /host/sys
mount -t devtmpfs dev /host/dev
mkdir -p /host/dev/pts /host/dev/shm
mount -t devpts devpts /host/dev/pts
mount -t tmpfs shm /host/dev/shm
mount -t tmpfs run /host/run
ip link set lo up
echo %(rmem)d > /proc/sys/net/core/rmem_default
echo %(rmem)d > /proc/sys/net/core/rmem_max
stty -F /dev/hvc0 raw -echo
stty -F /dev/hvc1 raw -echo
chroot /host /bin/sh "$job/job.sh" > /dev/hvc0 2> /dev/hvc1 < /dev/null
echo $? > "/host$job/rc"
sync
poweroff -f
"""


def _cpio(entries: list[tuple[str, int, bytes]]) -> bytes:
    """A newc cpio archive of (path, mode, data) entries (directories have mode 0o040755 and no data)."""
    out = bytearray()
    for ino, (name, mode, data) in enumerate([*entries, ("TRAILER!!!", 0, b"")], start=1):
        raw = name.encode() + b"\x00"
        fields = [ino, mode, 0, 0, 1, 0, len(data), 0, 0, 0, 0, len(raw), 0]
        out += b"070701" + "".join(f"{v:08X}" for v in fields).encode() + raw
        out += b"\x00" * (-len(out) % 4) + data
        out += b"\x00" * (-len(out) % 4)
    return bytes(out)


@dataclass(frozen=True)
class Image:
    vmlinux: Path
    initramfs: Path
    kernel: str


def build(cache: Path | None = None) -> Image:
    """Fetch and build the VM (idempotent: nothing is done when the cache holds the current kernel's build).

    One build at a time per cache (a lock file in it): `make test` starts one beside the venv's install, and the
    tests' own call then waits for it instead of fetching the same packages again."""
    cache = cache or cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    with open(cache / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        return _build(cache)


def _build(cache: Path) -> Image:
    ensure_host_packages()
    package = kernel_package()
    out = cache / package
    image = Image(out / "vmlinux", out / "initramfs.cpio", package)
    if image.vmlinux.exists() and image.initramfs.exists():
        return image
    print(f"vcan-vm: building the VM from {package} in {out}", file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out) as tmp:
        tmpdir = Path(tmp)
        fetched = subprocess.run(["apt-get", "download", package], cwd=tmpdir, capture_output=True, text=True)
        debs = list(tmpdir.glob("*.deb"))
        if not debs:
            raise VmError(f"apt-get download {package} failed: {fetched.stderr.strip()[-500:]}")
        root = tmpdir / "root"
        subprocess.run(["dpkg", "-x", str(debs[0]), str(root)], check=True)
        bzimage = next((root / "boot").glob("vmlinuz-*"))
        modules_root = next((root / "lib" / "modules").iterdir())
        kos = module_order(modules_root, MODULES)
        entries: list[tuple[str, int, bytes]] = [(d, 0o040755, b"") for d in
                                                 ("bin", "dev", "proc", "sys", "lib", "lib/modules", "host")]
        entries.append(("bin/busybox", 0o100755, BUSYBOX.read_bytes()))
        entries.append(("init", 0o100755, (INIT % {"rmem": RMEM_BYTES}).encode()))
        entries.append(("modules.order", 0o100644, "\n".join(k.name for k in kos).encode() + b"\n"))
        entries += [(f"lib/modules/{k.name}", 0o100644, k.read_bytes()) for k in kos]
        (out / "vmlinux.part").write_bytes(extract_vmlinux(bzimage.read_bytes()))
        (out / "initramfs.part").write_bytes(_cpio(entries))
    (out / "vmlinux.part").rename(image.vmlinux)
    (out / "initramfs.part").rename(image.initramfs)
    return image


# ---- running a command -------------------------------------------------------------------------------------------


def _host_khz() -> int:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("cpu MHz"):
            return int(float(line.split(":")[1]) * 1000)
    return 2_000_000


def _job_script(command: list[str], cwd: Path, env: dict[str, str]) -> str:
    lines = ["#!/bin/sh", "# written by tests.support.vcan_vm: the caller's environment and directory, vcan up, "
                          "the command"]
    lines += [f"export {k}={shlex.quote(v)}" for k, v in sorted(env.items())
              if k.isidentifier() and k not in ("PWD", "OLDPWD", "SHLVL", "_")]
    lines.append("export TRUNDLE_VCAN_VM=1")
    lines.append(f"export TRUNDLE_VCAN_VM_ACCEL={'kvm' if kvm_usable() else 'tcg'}")  # tests/vcan: realtime
    if not sys.stdout.isatty():  # the guest's stdout is a console: no colour codes for a caller that pipes
        lines.append("export NO_COLOR=1 PY_COLORS=0 TERM=dumb")
    for c in CHANNELS:
        lines.append(f"ip link add dev {c} type vcan && ip link set {c} up || exit {VM_FAILED_EXIT}")
    lines += [f"cd {shlex.quote(str(cwd))} || exit {VM_FAILED_EXIT}", shlex.join(command)]
    return "\n".join(lines) + "\n"


def _relay(path: Path, sink: object, done: threading.Event) -> None:
    """Copy what QEMU appends to `path` to `sink` until `done`, then the rest."""
    with open(path, "rb") as f:
        while True:
            chunk = f.read(65536)
            if chunk:
                sink.write(chunk)  # type: ignore[attr-defined]
                sink.flush()  # type: ignore[attr-defined]
            elif done.is_set():
                return
            else:
                time.sleep(0.05)


def run_in_vm(command: list[str], timeout: float, cwd: Path | None = None, memory_mb: int = 2048,
              cpus: int | None = None) -> int:
    image = build()
    qemu = shutil.which("qemu-system-x86_64")
    assert qemu is not None  # ensured by build()
    cwd = (cwd or Path.cwd()).resolve()
    cpus = cpus or min(os.cpu_count() or 1, 4)
    with tempfile.TemporaryDirectory(prefix="trundle-vm-") as tmp:
        job = Path(tmp)
        (job / "job.sh").write_text(_job_script(command, cwd, dict(os.environ)))
        for name in ("out", "err", "console"):
            (job / name).touch()
        accel = ["-accel", "kvm", "-cpu", "host"] if kvm_usable() else ["-accel", "tcg,thread=multi", "-cpu", "max"]
        security = "passthrough" if os.geteuid() == 0 else "none"
        append = (f"console=ttyS0 panic=-1 mitigations=off quiet tsc=reliable tsc_early_khz={_host_khz()} "
                  f"rdinit=/init trundle.job={job}")
        argv = [qemu, "-nodefaults", "-no-user-config", "-nographic", "-no-reboot", "-machine", "q35", *accel,
                "-m", str(memory_mb), "-smp", str(cpus), "-kernel", str(image.vmlinux), "-initrd",
                str(image.initramfs), "-append", append, "-serial", f"file:{job / 'console'}",
                "-fsdev", f"local,id=hostroot,path=/,security_model={security},multidevs=remap",
                "-device", "virtio-9p-pci,fsdev=hostroot,mount_tag=hostroot",
                "-device", "virtio-serial-pci",
                "-chardev", f"file,id=out,path={job / 'out'}", "-device", "virtconsole,chardev=out",
                "-chardev", f"file,id=err,path={job / 'err'}", "-device", "virtconsole,chardev=err",
                "-device", "virtio-rng-pci", "-monitor", "none"]
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                start_new_session=True)
        done = threading.Event()
        relays = [threading.Thread(target=_relay, args=(job / "out", sys.stdout.buffer, done), daemon=True),
                  threading.Thread(target=_relay, args=(job / "err", sys.stderr.buffer, done), daemon=True)]
        for t in relays:
            t.start()

        def kill() -> None:
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)

        previous = {s: signal.signal(s, lambda n, _f: (kill(), sys.exit(128 + n)))
                    for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            try:
                qemu_out, _ = proc.communicate(timeout=timeout)
            except subprocess.TimeoutExpired:
                kill()
                proc.communicate()
                print(f"vcan-vm: timed out after {timeout:g} s; the VM was powered off", file=sys.stderr)
                return TIMEOUT_EXIT
        finally:
            for s, h in previous.items():
                signal.signal(s, h)
            done.set()
            for t in relays:
                t.join(timeout=5)
        rc_file = job / "rc"
        if not rc_file.exists():
            console = (job / "console").read_text(errors="replace")[-2000:]
            print(f"vcan-vm: the VM ended without running the command (qemu exit {proc.returncode}): "
                  f"{qemu_out.decode(errors='replace').strip()[-1000:]}\n--- guest console ---\n{console}",
                  file=sys.stderr)
            return VM_FAILED_EXIT
        return int(rc_file.read_text().strip() or VM_FAILED_EXIT)


def run(command: list[str], timeout: float, mode: str = "auto") -> int:
    """Run `command` with vcan0/vcan1 (natively or in the VM, by `mode`); its exit code."""
    try:
        chosen, why = choose_mode(mode)
    except VmError as exc:
        print(f"vcan-vm: {exc}", file=sys.stderr)
        return VM_FAILED_EXIT
    print(f"vcan-vm: {why}", file=sys.stderr)
    if chosen == "native":
        try:
            return subprocess.run(command, timeout=timeout).returncode
        except subprocess.TimeoutExpired:
            print(f"vcan-vm: timed out after {timeout:g} s", file=sys.stderr)
            return TIMEOUT_EXIT
    try:
        return run_in_vm(command, timeout)
    except VmError as exc:
        print(f"vcan-vm: {exc}", file=sys.stderr)
        return VM_FAILED_EXIT


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.support.vcan_vm", description=DESCRIPTION,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timeout", type=float, default=900.0, help="power the VM off after this many seconds "
                        "(default 900); exit 124")
    parser.add_argument("--mode", choices=("auto", "native", "vm"), default="auto",
                        help="auto (default): native when this kernel has vcan, else the VM")
    parser.add_argument("--check", action="store_true", help="print the mode that would run and why; exit 0 if "
                        "any can")
    parser.add_argument("--build", action="store_true", help="fetch and build the VM (cached), then exit; with "
                        "--mode auto, nothing to do where this kernel has vcan")
    parser.add_argument("command", nargs=argparse.REMAINDER, help="-- COMMAND [ARG ...]")
    args = parser.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if args.check:
        try:
            print(choose_mode(args.mode)[1])
            return 0
        except VmError as exc:
            print(f"vcan-vm: {exc}", file=sys.stderr)
            return VM_FAILED_EXIT
    if args.build:
        try:
            if args.mode == "auto" and native_vcan_problem() is None:
                print("vcan-vm: this kernel has vcan: no VM needed")
                return 0
            image = build()
        except VmError as exc:
            print(f"vcan-vm: {exc}", file=sys.stderr)
            return VM_FAILED_EXIT
        print(f"vcan-vm: the VM is ready ({image.kernel}, in {image.vmlinux.parent})")
        return 0
    if not command:
        parser.error("give the command to run after --")
    return run(command, args.timeout, args.mode)


if __name__ == "__main__":
    sys.exit(main())
