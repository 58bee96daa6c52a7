"""The vcan suite (tests/vcan) from `make test`: in the QEMU VM of tools.vcan_vm when this kernel has no vcan.

Budget: the suite takes 3.5-6 min (204-355 s measured over 11 runs on this shared host) in the VM under software
emulation on 2 cores (6 tests; the VM itself boots in about 5 s), much less natively or with KVM; the VM is powered
off after VM_TIMEOUT whatever happens.
Where this kernel has vcan the suite has already run natively in this same session and this test skips; where neither
native vcan nor the VM can run, it skips saying why.
"""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from tools.vcan_vm import native_vcan_problem, vm_problem

ROOT = Path(__file__).resolve().parents[1]
VM_TIMEOUT = 900.0  # [s]
SUITE = ROOT / "tests" / "vcan"


@pytest.mark.e2e
@pytest.mark.timeout(VM_TIMEOUT + 120)
def test_the_vcan_suite_passes_in_the_vm(tmp_path):
    if native_vcan_problem() is None:
        pytest.skip("this kernel has vcan: tests/vcan ran natively in this session")
    problem = vm_problem()
    if problem is not None:
        pytest.skip(f"no native vcan and no VM: {problem}")
    report = tmp_path / "vcan.xml"  # written by the guest, on the host's filesystem
    proc = subprocess.run(
        [sys.executable, "-m", "tools.vcan_vm", "--mode", "vm", "--timeout", str(VM_TIMEOUT), "--",
         sys.executable, "-m", "pytest", str(SUITE), "-q", "-p", "no:cacheprovider", f"--junitxml={report}"],
        cwd=ROOT, capture_output=True, text=True, timeout=VM_TIMEOUT + 60)
    output = proc.stdout[-6000:] + proc.stderr[-4000:]
    assert "running in a QEMU VM" in proc.stderr, output
    assert proc.returncode == 0, output
    suite = ET.parse(report).getroot()
    suite = suite if suite.tag == "testsuite" else suite.find("testsuite")
    assert suite is not None, output
    tests, skipped = int(suite.get("tests", 0)), int(suite.get("skipped", 0))
    failed = int(suite.get("failures", 0)) + int(suite.get("errors", 0))
    expected = sum(1 for p in SUITE.glob("test_*.py") for line in p.read_text().splitlines()
                   if line.startswith("def test_"))
    assert (tests, skipped, failed) == (expected, 0, 0), output  # every vcan test ran, none skipped
