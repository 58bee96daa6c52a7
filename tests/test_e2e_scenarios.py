"""Closed loop through the whole stack (`trundle run --scenario NAME`) against the pure simulation of the same case.

The eight, posture parking and the report's hardest cases, with a CPU hog busy on one core, must end within 5 cm of
the pure simulation; their logs re-simulate bit for bit, and the eight bounds the odometry's drift with integer ticks.
Details: docs/testing.md#test_e2e_scenarios
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from bench.stack import hogs
from stack.core.cases import CASES, DEFAULT_DRIVE, simulate_case
from tests.support.procs import free_port, processes_mentioning
from tools.analysis.scenarios import load_run
from tools.logs import resim
from tools.logs.mcap_log import read_metadata
from trundle import msgs

pytestmark = pytest.mark.e2e

HEADING_DRIFT_BOUND = 3e-5  # [rad]
POSITION_DRIFT_BOUND = 1e-3  # [m]


@pytest.fixture(scope="module")
def busy_core():
    """A busy loop at default priority for as long as this module's cases run."""
    with hogs(1) as (hog,):
        yield hog


def run_scenario(name: str, out: Path) -> tuple[subprocess.CompletedProcess[str], Path, str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.run([sys.executable, "-m", "trundle", "run", "--scenario", name, "--zenoh", endpoint,
                           "--out-dir", str(out)], capture_output=True, text=True, timeout=400)
    run_dirs = sorted(out.iterdir())
    assert len(run_dirs) == 1, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc, run_dirs[0], endpoint


@pytest.fixture(scope="module")
def eight(busy_core, tmp_path_factory):
    return run_scenario("eight", tmp_path_factory.mktemp("eight"))


@pytest.fixture(scope="module")
def parking(busy_core, tmp_path_factory):
    return run_scenario("parking_behind", tmp_path_factory.mktemp("parking"))


HARD_CASES = ("parking_behind_k5", "reeds_shepp_v", "square_b02")  # and the eight: the report's hardest closed loops


@pytest.fixture(scope="module")
def hard(busy_core, tmp_path_factory):
    return {name: run_scenario(name, tmp_path_factory.mktemp(name)) for name in HARD_CASES}


def judged(result) -> dict:
    proc, run_dir, endpoint = result
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]
    assert processes_mentioning(endpoint) == []
    return json.loads((run_dir / "summary.json").read_text())["scenario"]


@pytest.mark.parametrize("fixture", ["eight", "parking"])
def test_closed_loop_ends_within_5_cm_of_the_pure_simulation(fixture, request):
    result = request.getfixturevalue(fixture)
    scenario = judged(result)
    case = CASES[scenario["name"]]
    # judged again here from the log, so the test does not only trust the launcher's summary
    closed = load_run(result[1] / "run.mcap", case, DEFAULT_DRIVE)
    assert closed is not None
    assert closed.t[-1] >= case.run_duration() - 0.05  # the whole case ran
    pure = simulate_case(case)
    end = pure.pose_at(float(closed.t[-1]))
    assert closed.final.distance_to(end) < 0.05
    assert scenario["final_vs_pure_m"] == pytest.approx(closed.final.distance_to(end), abs=1e-9)
    # and the closed loop meets the chapter's claim by itself
    ok, claim = closed.verdict()
    assert ok, f"{claim}: {closed.metrics()}"


@pytest.mark.parametrize("name", HARD_CASES)
def test_the_hardest_cases_end_within_5_cm_of_the_pure_simulation(name, hard, busy_core):
    assert busy_core.poll() is None  # the hog ran all along
    scenario = judged(hard[name])
    case = CASES[name]
    closed = load_run(hard[name][1] / "run.mcap", case, DEFAULT_DRIVE)
    assert closed is not None
    assert closed.t[-1] >= case.run_duration() - 0.05  # the whole case ran
    end = simulate_case(case).pose_at(float(closed.t[-1]))
    assert closed.final.distance_to(end) < 0.05, f"{closed.final} vs pure {end}: {closed.metrics()}"
    assert scenario["final_vs_pure_m"] == pytest.approx(closed.final.distance_to(end), abs=1e-9)


def test_eight_reference_path_is_recorded_and_tracked_below_1_cm_after_20_s(eight):
    _, run_dir, _ = eight
    scenario = judged(eight)
    with open(run_dir / "run.mcap", "rb") as f:
        stats = make_reader(f).get_summary().statistics
        f.seek(0)
        summary = make_reader(f).get_summary()
    counts = {summary.channels[cid].topic: n for cid, n in stats.channel_message_counts.items()}
    assert counts.get("/robot/reference_path") == 1  # sent once, served from then on
    assert scenario["closed_loop"]["time_to_5cm"] < 20.0


def odometry_vs_truth(run_dir: Path) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """Per common stamp: position and heading error of odometry against ground truth; and the stamps compared."""
    series: dict[str, dict[float, tuple[float, float, float]]] = {"/robot/odom": {}, "/sim/robot/ground_truth": {}}
    with open(run_dir / "run.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _s, channel, _m, decoded in reader.iter_decoded_messages(topics=list(series)):
            series[channel.topic][round(msgs.to_seconds(decoded.header.stamp), 6)] = msgs.pose_xytheta(
                decoded.pose.pose)
    odom, truth = series["/robot/odom"], series["/sim/robot/ground_truth"]
    common = sorted(set(odom) & set(truth))
    pos = np.array([math.hypot(odom[t][0] - truth[t][0], odom[t][1] - truth[t][1]) for t in common])
    head = np.array([abs(math.remainder(odom[t][2] - truth[t][2], 2 * math.pi)) for t in common])
    return pos, head, common


def test_eight_odometry_drift_with_integer_ticks_stays_within_the_stated_bound(eight):
    judged(eight)
    pos, head, common = odometry_vs_truth(eight[1])
    # compared all along the eight: localization publishes on every ticks message, so nearly every 10 ms sample (a
    # bridge behind the bus may shed a few) and never half a second without one
    assert len(common) > 0.9 * 94 * 100 and max(np.diff(common)) < 0.5
    assert pos.max() < POSITION_DRIFT_BOUND, f"max {pos.max():.6f} m"
    assert head.max() < HEADING_DRIFT_BOUND, f"max {head.max():.2e} rad"


def test_parking_arrives_forward_within_1_cm_and_1_degree_after_one_inversion(parking):
    scenario = judged(parking)
    m = scenario["closed_loop"]
    assert m["final_error"] < 0.01 and m["final_heading_error"] < math.radians(1.0)
    closed = load_run(parking[1] / "run.mcap", CASES["parking_behind"], DEFAULT_DRIVE)
    assert closed is not None
    moving = closed.v[np.abs(closed.v) > 1e-3]
    assert moving[-1] > 0  # the final approach is forward
    assert np.count_nonzero(np.diff(np.sign(moving)) != 0) <= 1  # with at most one motion inversion (Fig. 11.20)


# --- re-simulation on the recorded logs (tools.logs.resim): the cores are deterministic and stamp-driven -----------

@pytest.mark.parametrize("fixture, component", [("eight", "localization"), ("eight", "control"),
                                                ("parking", "control")])
def test_resim_of_unchanged_code_on_its_own_log_is_exactly_zero(fixture, component, request, tmp_path):
    _, run_dir, _ = request.getfixturevalue(fixture)
    out = tmp_path / "resim.mcap"
    assert resim.main([str(run_dir / "run.mcap"), "--component", component, "--out", str(out), "--check"]) == 0
    metadata = read_metadata(run_dir / "run.mcap")
    result = resim.RESIMS[component](run_dir / "run.mcap", resim.recorded_config(metadata, component, _no_args()),
                                     None)
    assert result.identical
    assert min(d.compared for d in result.diffs) > 1000  # thousands of outputs compared, not a handful
    with open(out, "rb") as f:  # the new outputs are a readable MCAP with as many messages
        stats = make_reader(f).get_summary().statistics
    assert stats.message_count == result.outputs * (2 if component == "control" else 1)


def test_resim_shows_what_a_calibration_change_does_to_the_recorded_eight(eight):
    _, run_dir, _ = eight
    metadata = read_metadata(run_dir / "run.mcap")
    cfg = resim.recorded_config(metadata, "localization", _no_args(["localization.separation_scale=1.01"]))
    result = resim.resim_localization(run_dir / "run.mcap", cfg, None)
    diff = {d.field: d for d in result.diffs}
    assert diff["v"].max_abs == 0.0  # v = r (w_R + w_L) / 2 does not depend on the separation d (11.14)
    # omega = r (w_R - w_L) / d scales by 1/1.01: the eight's peak |omega| of ~0.4 rad/s changes by ~4 mrad/s
    assert 1e-3 < diff["omega"].max_abs < 1e-2
    assert diff["yaw"].max_abs > 1e-3 and diff["x"].max_abs > 1e-3


def _no_args(overrides: list[str] | None = None):
    import argparse

    return argparse.Namespace(config=None, overrides=overrides or [])
