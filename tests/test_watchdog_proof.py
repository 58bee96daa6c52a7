"""`trundle can prove-watchdog`: the judge (`AxisProof`, pure) on made-up heartbeats, the emulator's switch for a
controller whose watchdog is off (emulator.enable_watchdog), the launcher's preflight sequence, and the command
against a real emulator process on a private virtual bus, watched by an independent listener on that bus."""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from firmware_emu.axis import Axis
from firmware_emu.watchdog import Watchdog
from tests.support.heartbeats import HeartbeatLog, idle_after
from tests.support.procs import Lines, free_port
from tools.preflight import watchdog_proof
from tools.preflight.watchdog_proof import (
    CLEAR_PERIODS,
    LISTEN_PERIODS,
    MARGIN_PERIODS,
    SCALE_INTERVALS,
    SILENCE_SLACK,
    AxisProof,
    Beat,
    Phase,
    Timing,
)
from trundle.config import Config, EmulatorConfig, load_config
from trundle.odrive.protocol import RATE_TOLERANCE, AxisError, AxisState

ROOT = Path(__file__).resolve().parents[1]
TRUNDLE = [sys.executable, "-m", "trundle"]
IDLE, CLOSED = int(AxisState.IDLE), int(AxisState.CLOSED_LOOP_CONTROL)
WATCHDOG = int(AxisError.WATCHDOG_TIMER_EXPIRED)
TIMING = Timing(watchdog_timeout=0.2, heartbeat_period=0.1)  # the defaults: expiry due 0.5 s after the last command
T0 = 1000.0  # [s] the proof starts; it arms at T0 + 0.1


def ready(node_id: int = 0, wheel: str = "left") -> AxisProof:
    """An axis heard IDLE with no error, about to be armed."""
    proof = AxisProof(node_id, wheel, TIMING, T0)
    proof.heartbeat(Beat(T0 + 0.05, IDLE, 0))
    assert proof.phase is Phase.READY
    return proof


def armed(node_id: int = 0, wheel: str = "left") -> AxisProof:
    proof = ready(node_id, wheel)
    proof.armed(T0 + 0.1)
    assert proof.phase is Phase.ARMED and proof.due() == pytest.approx(T0 + 0.6)
    return proof


# ---- the judge ------------------------------------------------------------------------------------------------------
def test_the_defaults_give_the_deadlines_the_help_states():
    assert TIMING.expiry_due == pytest.approx(0.5) and TIMING.settle_due == pytest.approx(0.3)
    assert TIMING.listen == pytest.approx(0.5) and Timing.of(Config()) == TIMING
    doc = watchdog_proof.DESCRIPTION
    assert f"{LISTEN_PERIODS} heartbeat periods" in doc and f"{MARGIN_PERIODS} heartbeat periods after the last" in doc
    assert f"{CLEAR_PERIODS} heartbeat periods after it" in doc and f"{SILENCE_SLACK:g} s after it" in doc
    assert "0.5 s at the defaults" in doc


def test_an_expiry_seen_in_time_then_cleared_proves_the_axis():
    proof = armed()
    proof.heartbeat(Beat(T0 + 0.15, IDLE, 0))  # sampled before the command acted: not evidence of anything yet
    assert proof.phase is Phase.ARMED
    proof.heartbeat(Beat(T0 + 0.25, CLOSED, 0))
    proof.heartbeat(Beat(T0 + 0.35, CLOSED, 0))
    proof.heartbeat(Beat(T0 + 0.45, IDLE, WATCHDOG))
    assert proof.phase is Phase.EXPIRED and not proof.settled
    assert proof.expiry == pytest.approx((0.25, 0.35))  # after the last closed-loop heartbeat, by the expiry's
    proof.clear_sent(T0 + 0.46)
    proof.heartbeat(Beat(T0 + 0.45, IDLE, WATCHDOG))  # stamped before Clear_Errors: ignored
    assert proof.phase is Phase.CLEARING
    proof.heartbeat(Beat(T0 + 0.55, IDLE, 0))
    assert proof.phase is Phase.PROVEN and proof.settled and proof.problem is None and not proof.wants_idle
    assert "idled by its watchdog 0.25-0.35 s after the last command" in proof.summary()


def test_an_expiry_in_the_first_heartbeat_after_arming_and_one_at_the_deadline_pass():
    quick = armed()
    quick.heartbeat(Beat(T0 + 0.12, IDLE, WATCHDOG))  # watchdog shorter than a heartbeat period: never seen closed
    assert quick.phase is Phase.EXPIRED and quick.expiry == pytest.approx((0.0, 0.02))
    edge = armed()
    edge.heartbeat(Beat(T0 + 0.3, CLOSED, 0))
    edge.heartbeat(Beat(T0 + 0.6, IDLE, WATCHDOG))  # stamped exactly at the deadline: in time
    assert edge.phase is Phase.EXPIRED


def test_heartbeats_steadily_slower_than_configured_stretch_the_deadline_as_far_as_the_rate_tolerance():
    """The vcan VM's case: watchdog_timeout 1 s, heartbeats configured every 0.2 s but coming 11 % slower (an
    emulator behind wall time, whose watchdog runs on the same clock), so the expiry shows past 1 + 3 x 0.2 s. Judged
    in the axis's own time it is in time; an expiry as late with heartbeats on time, or heartbeats 30 % slow (beyond
    the preflight's rate tolerance, where the stretch stops), is refused."""
    timing = Timing(watchdog_timeout=1.0, heartbeat_period=0.2)

    def proof_with(interval: float, expiry_beat: int) -> AxisProof:
        """Heartbeats every `interval` from T0, armed just after the first, the expiry in beat `expiry_beat`."""
        proof = AxisProof(0, "left", timing, T0)
        proof.heartbeat(Beat(T0, IDLE, 0))
        proof.armed(T0 + 0.01)
        for k in range(1, expiry_beat):
            proof.heartbeat(Beat(T0 + k * interval, CLOSED, 0))
        proof.heartbeat(Beat(T0 + expiry_beat * interval, IDLE, WATCHDOG))
        return proof

    slow = proof_with(0.222, 8)  # 1.77 s after the last command
    assert slow.time_scale() == pytest.approx(1.11) and slow.expiry_due() == pytest.approx(1.6 * 1.11)
    assert slow.phase is Phase.EXPIRED
    on_time = proof_with(0.2, 9)  # 1.79 s after
    assert on_time.time_scale() == pytest.approx(1.0) and on_time.phase is Phase.REFUSED
    assert on_time.problem is not None and "longer than configured" in on_time.problem
    far = proof_with(0.26, 8)  # 2.07 s after; the stretch stops at 1 + RATE_TOLERANCE: due within 1.92 s
    assert far.time_scale() == pytest.approx(1 + RATE_TOLERANCE) and far.phase is Phase.REFUSED
    few = AxisProof(0, "left", timing, T0)  # too few intervals to say anything of the rate
    for k in range(SCALE_INTERVALS):
        few.heartbeat(Beat(T0 + 0.3 * k, IDLE, 0))
    assert few.time_scale() == 1.0


def test_no_expiry_by_the_deadline_refuses_names_the_node_and_what_to_set_and_wants_it_idle():
    proof = armed(1, "right")
    for k in range(1, 6):  # closed loop at T0 + 0.2 .. 0.6: up to the deadline, nothing to judge yet
        proof.heartbeat(Beat(T0 + 0.1 + 0.1 * k, CLOSED, 0))
        assert proof.phase is Phase.ARMED
    proof.heartbeat(Beat(T0 + 0.7, CLOSED, 0))  # the first one stamped past it
    assert proof.phase is Phase.REFUSED
    assert proof.problem is not None
    assert proof.problem.startswith("right wheel (node 1, robot.right.node_id): still in CLOSED_LOOP_CONTROL 0.60 s")
    assert "its watchdog is off" in proof.problem
    assert "axis.config.enable_watchdog = True" in proof.problem
    assert "axis.config.watchdog_timeout = 0.2" in proof.problem
    assert proof.wants_idle and not proof.settled
    proof.idle_sent(T0 + 0.71)
    assert not proof.wants_idle and not proof.settled
    proof.heartbeat(Beat(T0 + 0.7, CLOSED, 0))  # before the IDLE request: not its answer
    assert not proof.settled
    proof.heartbeat(Beat(T0 + 0.8, IDLE, 0))
    assert proof.settled and proof.idle_confirmed is True
    assert "put IDLE (Set_Axis_State 1), its heartbeat confirms IDLE" in proof.summary()


def test_an_expiry_later_than_the_deadline_is_a_watchdog_timeout_longer_than_configured():
    proof = armed()
    proof.heartbeat(Beat(T0 + 0.3, CLOSED, 0))
    proof.heartbeat(Beat(T0 + 0.65, IDLE, WATCHDOG))
    assert proof.phase is Phase.REFUSED and proof.problem is not None
    assert "only in a heartbeat 0.55 s after the last command" in proof.problem
    assert "watchdog_timeout is longer than configured" in proof.problem
    assert "axis.config.watchdog_timeout = 0.2" in proof.problem and proof.wants_idle


def test_other_errors_refuse_before_arming_without_sending_and_after_arming_with_idle():
    for beat, text in ((Beat(T0 + 0.05, IDLE, int(AxisError.INVALID_STATE)), "axis error INVALID_STATE (0x00000001)"),
                       (Beat(T0 + 0.05, IDLE, 0, flags=0b010), "encoder error flag"),
                       (Beat(T0 + 0.05, CLOSED, 0), "already in CLOSED_LOOP_CONTROL before the proof"),
                       (Beat(T0 + 0.05, 4, 0), "in state 4; the proof arms from IDLE only")):
        before = AxisProof(0, "left", TIMING, T0)
        before.heartbeat(beat)
        assert before.phase is Phase.REFUSED and before.problem is not None, beat
        assert text in before.problem and before.problem.endswith("Nothing was sent"), before.problem
        assert before.settled and not before.wants_idle  # never armed: nothing to put IDLE
        assert before.summary() == "REFUSED before arming (nothing sent)"
    both = armed()
    both.heartbeat(Beat(T0 + 0.3, IDLE, WATCHDOG | int(AxisError.ESTOP_REQUESTED)))
    assert both.phase is Phase.REFUSED and both.problem is not None
    assert "WATCHDOG_TIMER_EXPIRED | ESTOP_REQUESTED" in both.problem and "more than the watchdog's expiry" in \
        both.problem and both.wants_idle
    flagged = armed()
    flagged.heartbeat(Beat(T0 + 0.3, IDLE, WATCHDOG, flags=0b001))
    assert flagged.phase is Phase.REFUSED and "motor error flag" in str(flagged.problem)
    refused_arm = armed()
    refused_arm.heartbeat(Beat(T0 + 0.2, IDLE, int(AxisError.INVALID_STATE)))  # the axis would not close the loop
    assert refused_arm.phase is Phase.REFUSED and "INVALID_STATE" in str(refused_arm.problem)
    not_idle = armed()
    not_idle.heartbeat(Beat(T0 + 0.4, CLOSED, WATCHDOG))
    assert not_idle.phase is Phase.REFUSED and "not IDLE" in str(not_idle.problem)


def test_an_axis_idled_by_something_else_or_never_closed_is_not_a_proof():
    other = armed()
    other.heartbeat(Beat(T0 + 0.2, CLOSED, 0))
    other.heartbeat(Beat(T0 + 0.3, IDLE, 0))  # disarmed with no expiry: not the watchdog
    assert other.phase is Phase.REFUSED and "something else disarmed it" in str(other.problem)
    never = armed()
    for k in range(1, 7):
        never.heartbeat(Beat(T0 + 0.1 + 0.1 * k, IDLE, 0))
    assert never.phase is Phase.REFUSED and "did not enter CLOSED_LOOP_CONTROL" in str(never.problem)


def test_missing_heartbeats_refuse_once_the_deadline_and_the_slack_have_passed():
    silent = AxisProof(1, "right", TIMING, T0)
    silent.clock(T0 + TIMING.listen + SILENCE_SLACK - 0.01)
    assert silent.phase is Phase.LISTEN and silent.wake_at() == pytest.approx(T0 + 1.0)
    silent.clock(T0 + TIMING.listen + SILENCE_SLACK + 0.01)
    assert silent.phase is Phase.REFUSED and silent.settled and not silent.wants_idle
    assert str(silent.problem).startswith("right wheel (node 1, robot.right.node_id): no heartbeat in 1.01 s")

    stopped = armed()
    stopped.heartbeat(Beat(T0 + 0.2, CLOSED, 0))
    stopped.clock(T0 + 1.09)  # 0.6 due + 0.5 slack: not yet
    assert stopped.phase is Phase.ARMED
    stopped.clock(T0 + 1.11)
    assert stopped.phase is Phase.REFUSED and stopped.wants_idle
    assert "no heartbeat 1.01 s after arming (the last one stamped 0.91 s ago)" in str(stopped.problem)
    stopped.idle_sent(T0 + 1.12)
    stopped.clock(T0 + 1.12 + TIMING.settle_due + SILENCE_SLACK + 0.01)  # nor any heartbeat to confirm IDLE
    assert stopped.settled and stopped.idle_confirmed is False and "NOT confirmed by a heartbeat" in stopped.summary()

    uncleared = armed()
    uncleared.heartbeat(Beat(T0 + 0.35, IDLE, WATCHDOG))
    uncleared.clear_sent(T0 + 0.36)
    uncleared.clock(T0 + 0.36 + TIMING.settle_due + SILENCE_SLACK + 0.01)
    assert uncleared.phase is Phase.REFUSED and "no heartbeat 0.81 s after Clear_Errors" in str(uncleared.problem)


def test_clear_errors_must_clear_within_its_window():
    proof = armed()
    proof.heartbeat(Beat(T0 + 0.35, IDLE, WATCHDOG))
    proof.clear_sent(T0 + 0.36)
    proof.heartbeat(Beat(T0 + 0.45, IDLE, WATCHDOG))  # the command and the heartbeat crossed: wait
    assert proof.phase is Phase.CLEARING
    proof.heartbeat(Beat(T0 + 0.67, IDLE, WATCHDOG))  # past 0.36 + 0.3
    assert proof.phase is Phase.REFUSED and "still 0.31 s after Clear_Errors" in str(proof.problem)


def test_the_judge_reads_no_clock(monkeypatch):
    class NoClock:
        def __getattr__(self, name: str) -> Any:
            raise AssertionError(f"the judge read time.{name}")

    monkeypatch.setattr(watchdog_proof, "time", NoClock())
    proof = armed()
    proof.heartbeat(Beat(T0 + 0.2, CLOSED, 0))
    proof.clock(T0 + 0.3)
    proof.heartbeat(Beat(T0 + 0.4, IDLE, WATCHDOG))
    proof.clear_sent(T0 + 0.41)
    proof.heartbeat(Beat(T0 + 0.5, IDLE, 0))
    assert proof.phase is Phase.PROVEN and proof.summary() and proof.to_dict()["phase"] == "proven"


def test_the_shell_must_follow_the_phases():
    proof = AxisProof(0, "left", TIMING, T0)
    with pytest.raises(ValueError, match="armed in phase listen"):
        proof.armed(T0)
    with pytest.raises(ValueError, match="Clear_Errors in phase listen"):
        proof.clear_sent(T0)


# ---- the emulator's watchdog switch ---------------------------------------------------------------------------------
def run_closed_loop(axis: Axis, seconds: float, dt: float = 1e-3) -> None:
    assert axis.request_state(CLOSED, 0.0) and axis.set_input_vel(0.0, 0.0, 0.0)
    for k in range(1, round(seconds / dt) + 1):
        axis.update(k * dt, dt, 0.0, 0.04)


def test_an_emulated_axis_with_its_watchdog_off_never_expires():
    on = Axis(0, EmulatorConfig(), 0.2)
    run_closed_loop(on, 0.3)
    assert on.state == AxisState.IDLE and on.error == AxisError.WATCHDOG_TIMER_EXPIRED
    off = Axis(0, EmulatorConfig(enable_watchdog=False), 0.2)
    run_closed_loop(off, 5.0)
    assert off.state == AxisState.CLOSED_LOOP_CONTROL and off.error == AxisError.NONE
    assert [e.kind for e in off.events if e.level == "warning"] == ["watchdog_disabled"]
    watchdog = Watchdog(0.2, enabled=False)
    watchdog.feed(0.0)
    assert watchdog.armed and not watchdog.expired(1e6)
    assert load_config(overrides=["emulator.enable_watchdog=false"]).emulator.enable_watchdog is False
    assert Config().emulator.enable_watchdog is True


# ---- the launcher's preflight: the proof after the listening check, the opt-out -------------------------------------
def launcher_preflight(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, codes: dict[str, int],
                       skip: bool = False) -> tuple[bool, list[str]]:
    """Launcher.preflight with `trundle can check` / `prove-watchdog` stubbed to exit with codes[subcommand]; (its
    verdict, the subcommands it ran in order)."""
    from tools.runtime import launcher

    ran: list[str] = []

    def fake_run(argv: list[str], **_kw: Any) -> subprocess.CompletedProcess[str]:
        sub = argv[argv.index("can") + 1]
        ran.append(sub)
        return subprocess.CompletedProcess(argv, codes[sub], stdout=f"{sub} said this\n", stderr="")

    monkeypatch.setattr(launcher.subprocess, "run", fake_run)
    args = argparse.Namespace(out_dir=str(tmp_path), can_log=None, no_emulator=True, viewer="off", config=None,
                              overrides=[], log_level="INFO", ready_timeout=30.0, skip_watchdog_proof=skip)
    return launcher.Launcher(Config(), args).preflight(), ran


def test_the_launcher_proves_the_watchdog_after_the_preflight_and_refuses_when_it_fails(tmp_path, monkeypatch,
                                                                                       caplog):
    caplog.set_level(logging.INFO, "launcher")
    assert launcher_preflight(tmp_path / "a", monkeypatch, {"check": 0, "prove-watchdog": 0}) == \
        (True, ["check", "prove-watchdog"])
    assert "watchdog proof: prove-watchdog said this" in caplog.text and "watchdog proof passed" in caplog.text
    logs = next((tmp_path / "a").iterdir()) / "logs"
    assert sorted(p.name for p in logs.iterdir()) == ["can-check.log", "watchdog-proof.log"]
    caplog.clear()
    assert launcher_preflight(tmp_path / "b", monkeypatch, {"check": 0, "prove-watchdog": 1}) == \
        (False, ["check", "prove-watchdog"])
    assert "watchdog proof failed (exit 1): not starting the bridge" in caplog.text
    assert launcher_preflight(tmp_path / "c", monkeypatch, {"check": 1, "prove-watchdog": 0}) == (False, ["check"])


def test_skip_watchdog_proof_runs_only_the_listening_preflight_and_says_it_is_unsafe(tmp_path, monkeypatch, caplog,
                                                                                     capsys):
    from tools.runtime import launcher

    caplog.set_level(logging.INFO, "launcher")
    assert launcher_preflight(tmp_path, monkeypatch, {"check": 0, "prove-watchdog": 1}, skip=True) == \
        (True, ["check"])
    assert "watchdog proof SKIPPED (--skip-watchdog-proof)" in caplog.text
    with pytest.raises(SystemExit):
        launcher.main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--skip-watchdog-proof UNSAFE: with --no-emulator, do not prove" in text


def test_help_says_what_it_does_and_that_it_arms_the_motors():
    done = subprocess.run([*TRUNDLE, "can", "prove-watchdog", "--help"], capture_output=True, text=True, timeout=60,
                          cwd=ROOT)
    assert done.returncode == 0
    text = " ".join(done.stdout.split())
    for needle in ("ARMS THE MOTORS BRIEFLY, AT ZERO VELOCITY", "WATCHDOG_TIMER_EXPIRED", "Clear_Errors",
                   "axis.config.enable_watchdog = True", "Set_Axis_State 1", "--skip-watchdog-proof", "--json"):
        assert needle in text, needle
    listing = subprocess.run([*TRUNDLE, "can", "--help"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert "prove-watchdog" in listing.stdout and "check" in listing.stdout


# ---- against a real emulator process --------------------------------------------------------------------------------
@contextlib.contextmanager
def emulator(endpoint: str, *settings: str) -> Iterator[HeartbeatLog]:
    """`trundle emu` on `endpoint` (with --set settings), ready and heard; stopped (then killed) at the end."""
    sets = [arg for s in settings for arg in ("--set", s)]
    proc = subprocess.Popen([*TRUNDLE, "emu", "--zenoh", endpoint, *sets], cwd=ROOT, stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    heard: HeartbeatLog | None = None
    try:
        Lines(proc).wait_for("emu ready", 60)
        heard = HeartbeatLog(endpoint)
        heard.wait_for("heartbeat of both nodes", lambda h: {x.node_id for x in h} >= {0, 1}, 30)
        yield heard
    finally:
        if heard is not None:
            heard.close()
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def prove(endpoint: str, *extra: str) -> tuple[subprocess.CompletedProcess[str], float, float]:
    """`trundle can prove-watchdog` on `endpoint`; (its outcome, when it started, when it ended [s, wall clock])."""
    start = time.time()
    done = subprocess.run([*TRUNDLE, "can", "prove-watchdog", "--zenoh", endpoint, *extra], capture_output=True,
                          text=True, timeout=60, cwd=ROOT)
    return done, start, time.time()


@pytest.mark.e2e
def test_against_the_emulator_the_watchdog_is_proven_and_both_axes_end_idle_with_no_error():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with emulator(endpoint) as heard:
        done, start, ended = prove(endpoint, "--json")
        after = heard.wait_for("IDLE, no error, after the proof", idle_after(ended))
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads(done.stdout)
    assert report["ok"] and report["problems"] == []
    assert [(a["node_id"], a["phase"]) for a in report["axes"]] == [(0, "proven"), (1, "proven")]
    for axis in report["axes"]:
        lo, hi = axis["expired_after_s"]  # the heartbeats around the expiry, after the last command
        assert lo <= hi and 0.2 <= hi <= report["expiry_due_s"], axis
    for node in (0, 1):  # what the test's own listener heard while the proof ran
        states = [(h.state, h.error) for h in after if h.node_id == node and start <= h.arrival <= ended]
        armed_at = states.index((CLOSED, 0))  # armed: it really closed the loop, with no error
        assert (IDLE, WATCHDOG) in states[armed_at:], states  # then its own watchdog idled it
    print(f"proof took {report['duration_s']:.3f} s, the command {ended - start:.2f} s")


@pytest.mark.e2e
def test_against_an_emulator_with_its_watchdog_off_it_refuses_names_the_nodes_and_leaves_them_idle():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with emulator(endpoint, "emulator.enable_watchdog=false") as heard:
        done, start, ended = prove(endpoint)
        after = heard.wait_for("IDLE, no error, after the proof", idle_after(ended))
    assert done.returncode == 1, done.stdout + done.stderr
    assert "refusing to arm" in done.stdout
    for who in ("left wheel (node 0, robot.left.node_id)", "right wheel (node 1, robot.right.node_id)"):
        line = next(p for p in done.stdout.splitlines() if who in p)
        assert "its watchdog is off" in line and "axis.config.enable_watchdog = True" in line, line
        assert "axis.config.watchdog_timeout = 0.2" in line
    assert done.stdout.count("put IDLE (Set_Axis_State 1), its heartbeat confirms IDLE") == 2
    assert all(h.error == 0 for h in after)  # never an expiry: the watchdog really was off
    for node in (0, 1):
        assert any(h.node_id == node and h.state == CLOSED and start <= h.arrival <= ended for h in after), \
            "the proof never armed it"
