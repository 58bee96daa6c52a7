"""Configuration: defaults, TOML files and --set overrides, with errors that say what to do."""

import pytest

from trundle.config import ConfigError, load_config


def test_defaults_are_valid_and_loopback():
    cfg = load_config()
    assert cfg.zenoh.endpoint.startswith("tcp/127.0.0.1:")
    assert cfg.can.interface == "zenoh"
    assert (cfg.robot.left.node_id, cfg.robot.right.node_id) == (0, 1)


def test_file_and_overrides(tmp_path):
    f = tmp_path / "robot.toml"
    f.write_text('[can]\ninterface = "socketcan"\nchannel = "can0"\n[control.params.posture]\nk1 = 0.5\n')
    cfg = load_config(f, ["control.params.posture.k2=4", "robot.left.direction=-1", 'scenario.goal=[1.0, 2.0, 0.5]'])
    assert (cfg.can.interface, cfg.can.channel) == ("socketcan", "can0")
    assert cfg.control.params["posture"] == {"k1": 0.5, "k2": 4}
    assert cfg.robot.left.direction == -1
    assert cfg.scenario.goal == [1.0, 2.0, 0.5]


def test_tables_merge_key_by_key():
    cfg = load_config(None, ['planning.params.chained.transform="11.23"', "planning.planner=chained"])
    assert cfg.planning.params == {"cubic": {"k_i": 3.0}, "chained": {"transform": "11.23"}}
    cfg = load_config(None, ["planning.params.cubic.k_i=5"])
    assert cfg.planning.params["cubic"] == {"k_i": 5}


@pytest.mark.parametrize("override, message", [
    ("control.k9=1", "unknown config key 'control.k9'"),
    ("control.goal_tolerance=0", "must be > 0"),
    ("robot.right.node_id=0", "must differ"),
    ("localization.method=magic", "euler, rk2 or exact"),
    ("scenario.goal=[1, 2]", "[x, y, theta]"),
    ("bridge.command_timeout=10", "must be below odrive.watchdog_timeout"),
    ("bridge.command_timeout=0", "must be > 0"),
    ("bridge.pair_window=0.01", "must be below odrive.encoder_period"),
    ("bridge.startup_timeout=-1", "'bridge.startup_timeout' must be > 0"),
    ("emulator.ground_truth_rate_hz=0", "'emulator.ground_truth_rate_hz' must be > 0"),
    ("control.stale_periods=0", "'control.stale_periods' must be > 0"),
    ("control.stale_periods=2.5", "must be an integer"),
    ('zenoh.endpoint="tcp/0.0.0.0:7447"', "not on loopback"),
    ('zenoh.endpoint="tcp/192.168.1.20:7447"', "zenoh.allow_remote = true"),
    ('launcher.respawn=["control", "firmware"]', "launcher.respawn names ['firmware']"),
    ("launcher.max_respawns=-1", "launcher.max_respawns must be >= 0"),
    ("launcher.respawn_delay=0", "'launcher.respawn_delay' must be > 0"),
    ('launcher.components=["emu", "bridge", "localization"]', "the real-time loop runs on one computer"),
    ('launcher.components=["planning", "planner"]', "distinct names from"),
    ('zenoh.mode="router"', "zenoh.mode must be peer or client"),
    ("zenoh.await_subscribers=-1", "'zenoh.await_subscribers' must be >= 0"),
    ('realtime.cpus=["last"]', "realtime.cpus must be a list of CPU indexes"),
])
def test_bad_values_are_refused_with_a_reason(override, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_config(None, [override])


def test_planning_headroom_scales_the_robot_bounds_but_not_bounds_given_explicitly():
    from stack.planning import limits_from

    cfg = load_config(None, ["planning.headroom=0.8"])
    lim = limits_from(cfg, {})
    assert (lim.v_max, lim.w_max, lim.wheel_max) == pytest.approx(
        (0.8 * cfg.robot.max_linear_speed, 0.8 * cfg.robot.max_angular_speed, 0.8 * cfg.robot.max_wheel_speed))
    assert limits_from(cfg, {"v_max": "0.3"}).v_max == 0.3  # a query's own bound is used as given
    with pytest.raises(ConfigError, match=r"planning.headroom must be in \(0, 1\]"):
        load_config(None, ["planning.headroom=1.5"])


def test_loopback_endpoints_need_no_opt_in_and_a_remote_one_is_taken_when_allowed():
    for endpoint in ("tcp/127.0.0.1:7447", "tcp/127.0.0.5:7450", "tcp/[::1]:7447", "udp/localhost:7447"):
        assert load_config(None, [f'zenoh.endpoint="{endpoint}"']).zenoh.endpoint == endpoint
    cfg = load_config(None, ['zenoh.endpoint="tcp/0.0.0.0:7447"', "zenoh.allow_remote=true"])
    assert cfg.zenoh.endpoint == "tcp/0.0.0.0:7447"


def test_the_shipped_roles_split_the_components_and_keep_the_loop_on_the_robot():
    from trundle.config import REALTIME_LOOP, role_profile

    robot = load_config(base=role_profile("robot"))
    base = load_config(base=role_profile("base"))
    assert set(REALTIME_LOOP) <= set(robot.launcher.components) and not robot.launcher.drive
    assert not set(REALTIME_LOOP) & set(base.launcher.components) and base.launcher.drive
    assert "planning" in base.launcher.components and "record" in base.launcher.components
    assert base.zenoh.mode == "client" and base.zenoh.connect and robot.zenoh.connect  # both join a router
    everything = load_config(base=role_profile("all") or None)
    assert set(everything.launcher.components) == set(robot.launcher.components) | set(base.launcher.components)
    with pytest.raises(ConfigError, match="role must be one of"):
        role_profile("drone")
