"""The soak (`bench.soak`, `make soak`): its judge on made-up figures that must pass and must fail, the helpers it
measures with, and a 60 s soak of the whole stack held to the same targets as the 10-minute one."""

from __future__ import annotations

import base64
import copy
import math

import numpy as np
import pytest

from bench import soak
from bench.soak import Figures, GoalResult, Loss, ProcessFigures, StageFigures, StageTally, judge
from tests.support.procs import processes_mentioning

MB = 2**20


def healthy() -> Figures:
    """Figures every target is met by: the judge must say nothing."""
    def proc(name: str, pid: int, rss: float, stages: tuple[str, ...] = ()) -> ProcessFigures:
        return ProcessFigures(name, pid, pid, int(rss * MB), int(rss * 1.02 * MB), fds_start=38, fds_end=39,
                              cpu_pct=5.0, stages={s: StageFigures(6000, 0, 0, 0, 0.3, 0.6, 4.0) for s in stages})

    procs = {
        "emu": proc("emu", 100, 63.0, ("output_lateness", "command_age")),
        "bridge": proc("bridge", 101, 63.0, ("frames_to_ticks", "frame_age", "command_forward")),
        "localization": proc("localization", 102, 52.0, ("ticks_to_odom", "odom_age")),
        "planning": proc("planning", 103, 79.0),
        "control": proc("control", 104, 52.0, ("odom_to_command", "command_age")),
        "record": proc("record", 105, 77.0),
        "launcher": proc("launcher", 106, 80.0),
    }
    procs["record"].loop_missed = 3  # shown, not judged: a 20 Hz loop's skipped deadlines
    loss = [Loss("robot/wheels/cmd control -> recorder", "stamps", 3000, 3000, True),
            Loss("robot/wheels/cmd control -> bridge -> CAN -> firmware_emu", "stamps", 3000, 3000, True),
            Loss("robot/wheels/cmd control periods", "periods", 3000, 3000, True),
            Loss("CAN bridge -> firmware_emu, whole run", "counters", 11268, 11256, False)]  # info: bring-up frames
    goals = [GoalResult((1.0, 0.5, math.pi / 2), True, 6.5, 0.0098, 0.001),
             GoalResult((0.0, 0.0, 0.0), True, 9.3, 0.0078, 0.002)]
    return Figures(60.0, 47.0, procs, loss, goals, list(goals), {}, [], [])


def test_healthy_figures_pass():
    assert judge(healthy()) == []


def failing(change) -> list[str]:
    f = copy.deepcopy(healthy())
    change(f)
    return judge(f)


def test_rss_growth_above_five_percent_fails_and_at_five_passes():
    def grow(by: float):
        def change(f: Figures) -> None:
            p = f.processes["launcher"]
            p.rss_end = round(p.rss_start * (1 + by))
        return change

    assert failing(grow(0.05)) == []
    (line,) = failing(grow(0.06))
    assert line.startswith("launcher: RSS grew 6.0 %")


def test_a_single_compute_sample_above_10_ms_fails():
    def change(f: Figures) -> None:
        f.processes["control"].stages["odom_to_command"] = StageFigures(3000, 1, 0, 0, 0.3, 0.5, 12.9)

    (line,) = failing(change)
    assert line == "control: 1 of 3000 odom_to_command samples above 10 ms (max 12.9 ms)"


def test_an_age_is_judged_by_its_p99_and_its_samples_above_10_ms_are_shown():
    def few(f: Figures) -> None:
        f.processes["control"].stages["command_age"] = StageFigures(3000, 2, 0, 0, 2.0, 3.0, 12.9)

    def many(f: Figures) -> None:
        f.processes["control"].stages["command_age"] = StageFigures(3000, 45, 0, 0, 2.0, 10.4, 30.0)

    assert failing(few) == []  # two late deliveries in 3000: the host, not a stage missing its deadline
    (line,) = failing(many)
    assert line == "control: command_age p99 10.4 ms, above 10 ms (45 of 3000 samples above it, max 30.0 ms)"


def test_without_timing_a_missed_deadline_or_one_host_pause_passes_a_stall_or_an_outage_fails():
    def late(f: Figures) -> None:  # fails the timing targets, twice
        f.processes["control"].stages["odom_to_command"] = StageFigures(3000, 1, 0, 0, 0.3, 0.5, 12.9)
        f.processes["emu"].stages["command_age"] = StageFigures(6000, 71, 0, 0, 3.4, 10.4, 24.0)

    def paused(f: Figures) -> None:  # one sample past the guard: the whole computer paused once
        f.processes["emu"].stages["command_age"] = StageFigures(6000, 300, 0, 0, 10.4, 36.6, 70.0)

    def stalled(f: Figures) -> None:  # late past the guard in more than 1 % of its samples
        f.processes["localization"].stages["odom_age"] = StageFigures(6000, 90, 0, 0, 2.0, 1000 * soak.STALL_S + 1,
                                                                      80.0)

    def outage(f: Figures) -> None:
        f.processes["bridge"].stages["frame_age"] = StageFigures(6000, 3, 0, 0, 2.0, 4.0, 1000 * soak.OUTAGE_S + 1)

    assert len(failing(late)) == 2 and len(failing(paused)) == 1
    for change, expected in ((late, 0), (paused, 0), (stalled, 1), (outage, 1)):
        f = copy.deepcopy(healthy())
        change(f)
        assert len(judge(f, timing=False)) == expected, change.__name__
    f = copy.deepcopy(healthy())
    stalled(f)
    (line,) = judge(f, timing=False)
    assert line.startswith("localization: odom_age p99 61.0 ms, beyond control's staleness guard (60 ms)")
    assert abs(soak.STALL_S - 3 / 50) < 1e-12  # control.stale_periods at control.rate_hz, the defaults
    f = copy.deepcopy(healthy())
    outage(f)
    (line,) = judge(f, timing=False)
    assert line.startswith(f"bridge: frame_age max {1000 * soak.OUTAGE_S + 1:.1f} ms, beyond the motor controllers'")


def test_samples_never_seen_and_a_stage_with_no_samples_fail():
    def change(f: Figures) -> None:
        f.processes["bridge"].stages["frame_age"].evicted = 12
        f.processes["localization"].stages["odom_age"].n = 0

    lines = failing(change)
    assert len(lines) == 2
    assert "12 frame_age samples never seen" in lines[0]
    assert lines[1] == "localization: no odom_age samples in the window"


def test_file_descriptors_may_grow_by_the_slack_not_more():
    def more(n: int):
        def change(f: Figures) -> None:
            p = f.processes["record"]
            p.fds_end = p.fds_start + n
        return change

    assert failing(more(soak.FD_SLACK)) == []
    (line,) = failing(more(soak.FD_SLACK + 1))
    assert line.startswith(f"record: {soak.FD_SLACK + 1} more open file descriptors")


def test_one_lost_command_fails_but_a_loss_shown_for_information_does_not():
    def lose(i: int):
        def change(f: Figures) -> None:
            f.loss[i].received -= 1
        return change

    (line,) = failing(lose(1))
    assert line.startswith("robot/wheels/cmd control -> bridge -> CAN -> firmware_emu: 1 of 3000 lost")
    assert failing(lose(3)) == []


def test_a_goal_not_reached_or_reached_away_from_ground_truth_fails():
    def change(f: Figures) -> None:
        f.goals[0] = GoalResult((1.0, 0.5, math.pi / 2), False, 60.0, state="regulating")
        f.warmup_goals[1] = GoalResult((0.0, 0.0, 0.0), True, 9.0, 0.08, 0.0)

    lines = failing(change)
    assert len(lines) == 2
    assert "not reached within 60 s (control 'regulating')" in lines[0]
    assert "ground truth is 8.0 cm" in lines[1]
    assert failing(lambda f: f.goals.clear()) == ["no goal was driven to in the window"]


def test_a_restart_a_missing_process_and_an_orphan_fail():
    def change(f: Figures) -> None:
        f.processes["control"].pid_end = 999  # a new control process by the end
        f.processes["planning"].pid_end = None  # gone
        f.restarts = {"control": 1}
        f.missing = ["view"]
        f.orphans = [4242]

    lines = failing(change)
    assert len(lines) == 5, lines
    assert any("control: a new process at the end (pid 104 -> 999)" in x for x in lines)
    assert "planning: gone before the end of the window" in lines
    assert "control: restarted 1 time(s) by the launcher" in lines
    assert "view: not running at the start of the window" in lines
    assert "processes left after the stack stopped: [4242]" in lines


def answer(count: int, overruns: int, samples: list[tuple[float, float]]) -> dict:
    """One stage of a stats answer as a component sends it (`LatencyStats.packed`: base64 of float64 arrays)."""
    def packed(values: tuple[float, ...]) -> str:
        return base64.b64encode(np.asarray(values, dtype="<f8").tobytes()).decode()
    at, latency = zip(*samples, strict=True)
    return {"count": count, "overruns": overruns, "at": packed(at), "latency": packed(latency)}


def test_a_stage_tally_counts_its_window_and_the_samples_its_ring_dropped():
    t = StageTally(since=100.0, keep_stamps=True)
    # first answer: two samples before the window, two in it; the component counted 10 so far
    t.take(answer(10, 1, [(99.0, 0.001), (99.5, 0.001), (100.5, 0.002), (101.0, 0.012)]))
    # next answer overlaps the first (asked from a second before the newest taken) and 6 more were counted, of which
    # only 4 are still kept: 2 never seen
    t.take(answer(16, 2, [(101.0, 0.012), (103.0, 0.001), (103.5, 0.001), (104.0, 0.001), (104.5, 0.02)]))
    f = t.figures()
    assert (f.n, f.over, f.overruns, f.evicted) == (6, 2, 1, 2)
    assert f.max_ms == pytest.approx(20.0)
    assert list(t.stamps) == pytest.approx([100.498, 100.988, 102.999, 103.499, 103.999, 104.48])


def test_stamps_are_matched_within_a_tenth_of_a_millisecond_and_counted_per_receiver():
    sent = np.array([1.00, 1.02, 1.04])
    assert soak.matched(sent, np.array([1.00, 1.00003, 1.04])) == 2
    assert soak.matched(sent, np.array([1.00, 1.00003, 1.02, 1.02, 1.04]), times=2) == 2  # 1.04 reached once
    assert soak.matched(sent, np.array([1.0003, 1.0197])) == 0


def test_grid_gaps_count_the_empty_slots_of_the_window_a_stream_that_stops_early_too():
    t = 1_700_000_000.0
    stamps = t + 0.003 + 0.01 * np.array([0, 1, 2, 4, 5, 9])
    assert soak.grid_gaps(stamps, 0.01, t, t + 0.099) == (10, 6)
    assert soak.grid_gaps(stamps, 0.01, t, t + 0.199) == (20, 6)  # silent for the last 0.1 s
    assert soak.grid_gaps(stamps[3:], 0.01, t, t + 0.099) == (10, 3)  # started late
    assert soak.grid_gaps(np.array([]), 0.01, t, t + 0.1) == (10, 0)


def test_control_periods_are_counted_over_the_whole_window():
    t = 1_700_000_000.0
    stamps = t + 0.0001 + 0.02 * np.arange(50)  # one command in each 20 ms period of the first second
    assert soak.periods_held(stamps, 20_000_000, t, t + 1.0) == (50, 50)
    assert soak.periods_held(stamps, 20_000_000, t, t + 2.0) == (100, 50)  # control silent for the second second
    assert soak.periods_held(np.delete(stamps, 7), 20_000_000, t, t + 1.0) == (50, 49)


def test_bursts_group_misses_close_in_time():
    misses = [("bridge", "frame_age", 10.00, 14.0), ("control", "command_age", 10.02, 12.0),
              ("emu", "command_age", 10.05, 20.0), ("emu", "output_lateness", 30.0, 11.0)]
    first, second = soak.bursts(misses)
    assert first["components"] == ["bridge", "control", "emu"] and first["samples"] == 3
    assert first["worst_ms"] == 20.0
    assert second["where"] == ["emu.output_lateness"]


SOAK_S = 60.0


@pytest.mark.e2e
@pytest.mark.timeout(900)
def test_a_60_s_soak_meets_every_target_but_the_timing_ones(capsys):
    """The soak of `make soak`, for 60 s after a warm-up (two goals and 20 s: the one-time allocations of start-up
    and of the first plans stay out of the window, see bench.soak), held to the same targets but the 10 ms deadlines:
    those are speed targets on a shared machine (a fresh clone's run failed one with 3.6 % of the CPU time stolen by
    the hypervisor), for `make soak`; here every stage's p99 is held to control's staleness guard and its worst
    sample to the motor controllers' watchdog timeout, and the figures are
    printed. With the live viewer, as `make soak` and `trundle run` have it: its memory levels off within the
    warm-up (it took minutes while its inboxes' rings were 10,000 samples deep: the README's soak paragraph)."""
    figures = soak.soak(SOAK_S)
    failures = judge(figures, timing=False)
    with capsys.disabled():
        print("\nFIGURES " + soak.table(figures, failures))
    assert processes_mentioning(figures.info["endpoint"]) == []  # nothing of the stack left behind
    assert figures.duration_s >= SOAK_S and len(figures.goals) >= 4
    assert failures == [], "\n".join(failures)


def test_steal_is_taken_over_the_samples_that_bracket_a_stretch_and_its_baseline_over_the_window():
    times = [0.00, 0.02, 0.04, 0.06, 0.08, 0.10]
    ticks = [5, 5, 7, 7, 7, 9]  # 2 ticks stolen between 0.02 and 0.04 s, 2 between 0.08 and 0.10 s
    assert soak.steal_within(times, ticks, 0.025, 0.035) == 2  # a stretch inside one sampling period still sees it
    assert soak.steal_within(times, ticks, 0.04, 0.08) == 0
    assert soak.steal_within(times, ticks, -1.0, 9.0) == 4  # clamped to the samples there are
    assert soak.steal_within([], [], 0.0, 1.0) == 0
    # stretches of 20 ms from 0: [0, .02] none, [.02, .04] 2, [.04, .06] none, [.06, .08] none, [.08, .10] 2
    assert soak.steal_baseline(times, ticks, 0.02, 0.0, 0.1) == pytest.approx(2 / 5)
    assert math.isnan(soak.steal_baseline(times, ticks, 0.5, 0.0, 0.1))


def test_the_steal_sampler_samples_until_stopped():
    sampler = soak.StealSampler(period=0.001)
    sampler.start()
    while len(sampler.times) < 3:
        sampler._stop.wait(0.001)  # polling for its first samples
    sampler.stop()
    n = len(sampler.times)
    assert n == len(sampler.ticks) >= 3
    assert list(sampler.times) == sorted(sampler.times)
    assert all(b >= a for a, b in zip(sampler.ticks, sampler.ticks[1:], strict=False))
    assert not sampler._thread.is_alive()
