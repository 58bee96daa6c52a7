"""The vcan suite (tests/vcan) from `make test`: in the QEMU VM of tests.support.vcan_vm when this kernel has no vcan.

The whole suite under KVM; under software emulation only the vcan0 link-fault test, which no test on the default bus
can stand in for. It skips where the suite ran natively, or where no VM can run.
Details: docs/testing.md#test_vcan
"""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from tests.support.vcan_vm import kvm_usable, native_vcan_problem, vm_problem

ROOT = Path(__file__).resolve().parents[1]
VM_TIMEOUT = 600.0  # [s]
SUITE = ROOT / "tests" / "vcan"
# What holds under software emulation and nothing else in `make test` covers (docs/testing.md#test_vcan).
UNDER_EMULATION = [str(SUITE / "test_link_fault.py"), "-m", "not realtime"]
# No hypothesis plugin in the guest (tests/vcan use none): its import alone took 90 s of the VM's start under TCG.
GUEST_PYTEST = ["-p", "no:cacheprovider", "-p", "no:hypothesispytest"]


def selected(args: list[str]) -> list[str]:
    """The test ids `args` select, collected here on the host (collection needs no vcan)."""
    done = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider", *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    return [line for line in done.stdout.splitlines() if "::" in line]


@pytest.mark.e2e
@pytest.mark.timeout(VM_TIMEOUT + 240)
def test_the_vcan_suite_passes_in_the_vm(tmp_path):
    if native_vcan_problem() is None:
        pytest.skip("this kernel has vcan: tests/vcan ran natively in this session")
    problem = vm_problem()
    if problem is not None:
        pytest.skip(f"no native vcan and no VM: {problem}")
    args = [str(SUITE)] if kvm_usable() else UNDER_EMULATION
    expected = selected(args)
    assert expected, args
    report = tmp_path / "vcan.xml"  # written by the guest, on the host's filesystem
    proc = subprocess.run(
        [sys.executable, "-m", "tests.support.vcan_vm", "--mode", "vm", "--timeout", str(VM_TIMEOUT), "--",
         sys.executable, "-m", "pytest", *args, "-q", *GUEST_PYTEST, f"--junitxml={report}"],
        cwd=ROOT, capture_output=True, text=True, timeout=VM_TIMEOUT + 60)
    output = proc.stdout[-6000:] + proc.stderr[-4000:]
    assert "running in a QEMU VM" in proc.stderr, output
    assert proc.returncode == 0, output
    suite = ET.parse(report).getroot()
    suite = suite if suite.tag == "testsuite" else suite.find("testsuite")
    assert suite is not None, output
    tests, skipped = int(suite.get("tests", 0)), int(suite.get("skipped", 0))
    failed = int(suite.get("failures", 0)) + int(suite.get("errors", 0))
    assert (tests, skipped, failed) == (len(expected), 0, 0), output  # every selected test ran, none skipped
