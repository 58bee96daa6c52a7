"""Configuration of every component: typed defaults, TOML overrides, `--set section.key=value` overrides.

The defaults embedded here are the ones `make run` uses. A TOML file (``--config FILE``) overrides any subset, with the
same section and key names; ``--set`` overrides single keys on the command line. Every quantity is SI (metres,
radians, seconds) unless its name says otherwise (``*_hz``, ``*_turns_s``).
"""

from __future__ import annotations

import dataclasses
import ipaddress
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib


class ConfigError(ValueError):
    """A configuration value is missing, unknown or out of range; the message says which and what to do."""


@dataclass
class ZenohConfig:
    # Rendezvous endpoint: the first process to start listens here, every later one connects to it.
    # Loopback by default, so nothing leaves the machine; another address (e.g. "tcp/0.0.0.0:7447") needs allow_remote.
    endpoint: str = "tcp/127.0.0.1:7447"
    # Extra endpoints to connect to (other machines' stacks, a `trundle router`).
    connect: list[str] = field(default_factory=list)
    # "peer": the processes mesh on the rendezvous endpoint (and reach zenoh.connect too). "client": a process joins
    # only the routers of zenoh.connect and listens nowhere, so everything it sends or gets passes a router and its
    # access control (a base station's processes, beside the router on their host).
    mode: str = "peer"
    # A rendezvous endpoint off loopback makes every process of the stack listen where other machines reach it:
    # refused unless this says it is meant.
    allow_remote: bool = False
    # Mutual TLS on the links to tls/ endpoints (a `trundle router` with router.certs): the folder `trundle certs`
    # wrote, and the certificate a process presents, by name: DIR/<identity>.crt and .key, the CN the router's access
    # control knows. {namespace} and {component} stand for the robot's namespace and the process's name: a robot's
    # processes each present their own ("{namespace}.{component}": robot.control, robot.bridge; the robot profile's),
    # a base's all "base" (the base profile's). "" = none.
    certs: str = ""
    identity: str = ""
    # At start, wait up to this long [s] until every publisher of the process has a subscriber before it starts its
    # work: a process joining the mesh learns the others' subscriptions only once gossip has connected it to them, and
    # a put before that reaches no one (under load the bridge's first mirrored frames were missing from the log).
    # `trundle run` sets it to 3 s for its processes when it runs a recorder (which subscribes to every key), unless
    # you --set it, so the log holds each stream from its first message. 0 = do not wait.
    await_subscribers: float = 0.0


def endpoint_host(endpoint: str) -> str:
    """The host of a Zenoh endpoint: "tcp/127.0.0.1:7447" -> "127.0.0.1"; "tcp/[::1]:7447" -> "[::1]"."""
    addr = endpoint.split("/", 1)[1] if "/" in endpoint else endpoint
    return addr.rsplit(":", 1)[0]


def is_loopback_endpoint(endpoint: str) -> bool:
    """Whether a Zenoh endpoint ("tcp/127.0.0.1:7447", "udp/[::1]:7447", "unixsock-stream/...") stays on this host."""
    if endpoint.startswith("unixsock"):
        return True
    host = endpoint_host(endpoint).strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name, or 0.0.0.0's like: not provably this host alone


PYTHON_CAN = "python-can"  # can.interface value: let python-can's own configuration choose


@dataclass
class CanConfig:
    # Any python-can interface: "zenoh" (the default virtual bus on loopback), "socketcan" (channel "can0"), "pcan",
    # "kvaser", ...; or "python-can": whatever python-can's own configuration says (CAN_INTERFACE, CAN_CHANNEL,
    # CAN_BITRATE, CAN_CONFIG, ~/.canrc, /etc/can.conf, ~/can.conf; section `context`), as its docs describe.
    interface: str = "zenoh"
    channel: str = "vcan0"  # "" leaves it to python-can's configuration
    bitrate: int = 1_000_000  # [bit/s]; 0 leaves it to python-can's configuration (SocketCAN sets it with `ip link`)
    # Extra keyword arguments passed to can.Bus (interface specific), e.g. {receive_own_messages = false}.
    options: dict[str, Any] = field(default_factory=dict)
    context: str = ""  # section of python-can's config file to read ("" = [default])


@dataclass
class OdriveConfig:
    # How the motor controllers are configured to talk CAN Simple: the emulator behaves so, and `trundle can check`
    # expects it of real ones (odrivetool: axis.config.can.heartbeat_rate_ms, .encoder_rate_ms (and
    # .encoder_count_rate_ms), axis.config.enable_watchdog = True with axis.config.watchdog_timeout).
    heartbeat_period: float = 0.1  # [s]
    encoder_period: float = 0.01  # Get_Encoder_Estimates and Get_Encoder_Count cycle [s]
    watchdog_timeout: float = 0.2  # an axis idles this long after its last Set_Input_Vel [s]


@dataclass
class WheelConfig:
    node_id: int
    # +1 if positive motor turns drive the robot forward, -1 for a mirrored mount.
    direction: int = 1


@dataclass
class RobotConfig:
    namespace: str = "robot"
    wheel_radius: float = 0.05  # r in (11.14) [m]
    wheel_separation: float = 0.30  # d in (11.14) [m]
    gear_ratio: float = 10.0  # motor turns per wheel turn
    encoder_cpr: int = 8192  # encoder counts per motor turn
    max_wheel_speed: float = 10.0  # |omega_R|, |omega_L| bound used by control [rad/s at the wheel]
    max_linear_speed: float = 0.5  # |v| bound [m/s]
    max_angular_speed: float = 2.0  # |omega| bound [rad/s]
    left: WheelConfig = field(default_factory=lambda: WheelConfig(node_id=0))
    right: WheelConfig = field(default_factory=lambda: WheelConfig(node_id=1))

    @property
    def counts_per_wheel_turn(self) -> float:
        return self.encoder_cpr * self.gear_ratio


@dataclass
class EmulatorConfig:
    rate_hz: float = 1000.0  # firmware loop and plant integration rate
    ground_truth_rate_hz: float = 100.0
    # Motor and drive train, per wheel. Inertia is the rotor plus half the robot mass reflected through the gear.
    rotor_inertia: float = 1.0e-4  # [kg m^2]
    robot_mass: float = 10.0  # [kg]
    torque_constant: float = 0.04  # [Nm/A]
    viscous_friction: float = 1.0e-5  # [Nm/(rad/s)] at the motor
    coulomb_friction: float = 5.0e-3  # [Nm] at the motor
    current_limit: float = 5.0  # [A]
    vel_limit_turns_s: float = 20.0  # [motor turns/s]
    vel_gain: float = 0.8  # velocity PI proportional gain [A/(rad/s)]
    vel_integrator_gain: float = 25.0  # velocity PI integral gain [A/rad]
    vel_ramp_rate_turns_s2: float = 50.0  # used in VEL_RAMP input mode [motor turns/s^2]
    encoder_bandwidth: float = 1000.0  # encoder PLL bandwidth [rad/s]
    bus_voltage: float = 24.0  # [V]
    # Initial ground-truth pose [x m, y m, theta rad].
    initial_pose: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # The axes' watchdog (odrive.watchdog_timeout), as axis.config.enable_watchdog on an ODrive. false: an axis never
    # idles by itself when commands stop, a misconfigured controller, to test `trundle can prove-watchdog` against.
    enable_watchdog: bool = True


@dataclass
class BridgeConfig:
    # Wheel commands are forwarded as they arrive. Once the newest is older than command_timeout [s], zeros go out at
    # command_rate_hz instead (so the controllers' watchdogs see a live host commanding a stop).
    command_rate_hz: float = 100.0
    command_timeout: float = 0.1
    # After an axis drops out (watchdog expiry, estop, any error) both wheels are held at zero. "watchdog": re-arm an
    # axis whose only error is the watchdog expiry once fresh wheel commands flow again (the emulator's default);
    # "never": leave it disarmed until the bridge is restarted (the safe choice on a real robot: someone looks first).
    rearm: str = "watchdog"
    startup_timeout: float = 3.0  # time for both axes to report CLOSED_LOOP_CONTROL [s]
    input_mode: str = "PASSTHROUGH"  # or "VEL_RAMP"
    # Left and right encoder frames closer than this in time are one sample [s]; keep below the encoder period.
    pair_window: float = 0.005
    # No frame at all for this long, while frames used to arrive, is a bus fault (controllers off, bus-off) [s];
    # a failed send or receive is one at once. Keep above the heartbeat period.
    bus_silence_timeout: float = 0.5
    # A received frame older than this (its stamp against the wall clock) means the bridge has fallen behind the bus:
    # it then drains the queue and decodes only the newest frame of each id (`bridge.backlog`; superseded frames are
    # counted as shed_frames, written to can_log, not published on can/rx). 0 = decode every frame however late [s].
    max_frame_lag: float = 0.1
    # Raw frames are mirrored on can/rx and can/tx (for the log, replay and inspection, not for control) in one message
    # per this period [s]: a message costs every receiver a wake-up, and at the default rates the mirror would be most
    # of the messages on the machine. 0 = one message per read of the bus and per command.
    mirror_period: float = 0.1
    # Also write every raw frame to this file, in a CAN tools' format chosen by its suffix: .log (candump, for
    # canplayer), .asc, .blf (Vector), .csv, .trc. "" = none (the MCAP's can/rx and can/tx hold them anyway).
    can_log: str = ""


@dataclass
class LocalizationConfig:
    rate_hz: float = 100.0
    method: str = "exact"  # "euler", "rk2" or "exact" (spec notes, section 11.7)
    # Calibration multipliers on robot.wheel_radius (per wheel) and robot.wheel_separation, 1.0 = nominal.
    left_radius_scale: float = 1.0
    right_radius_scale: float = 1.0
    separation_scale: float = 1.0
    # Pose of base_link in frame odom at start [x m, y m, theta rad]; set it to emulator.initial_pose to make odom
    # coincide with the emulator's world frame.
    initial_pose: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Ticks stamped further ahead of the wall clock than this are refused [s]: odometry moves forward only, so one
    # tick from the future (a bad clock, a corrupt frame) would make every later one out of order and freeze the pose
    # while control kept acting on it. 0 turns the check off (ticks with synthetic stamps).
    max_future_stamp: float = 0.5
    # File holding the newest odometry state (`stack.odometry_store`), so that a restarted localization goes on in
    # the same odom frame; "" keeps none. `trundle run` puts one in the run directory. A state older than
    # resume_within [s] is not resumed from (a new frame starts at initial_pose, and says so).
    state_file: str = ""
    resume_within: float = 30.0


@dataclass
class PlanningConfig:
    # One of stack.core.planners.PLANNERS: cubic, chained, parameterized, optimal_cubic, reeds_shepp; or "none": the
    # goal goes straight to a regulation controller, with no path.
    planner: str = "cubic"
    # Parameters per planner, e.g. {cubic = {k_i = 3.0}, chained = {transform = "11.23"}}; see `trundle plan --help`.
    params: dict[str, Any] = field(default_factory=lambda: {"cubic": {"k_i": 3.0}})
    # Fraction of robot.max_* (v, w, wheel) the timing law plans with, so that the tracking controller keeps the rest
    # for feedback: a trajectory planned right at the bounds leaves none, and any lag then saturates. Bounds given
    # explicitly in a plan query (v_max=...) are used as given.
    headroom: float = 0.9
    # The goal and the path go out when adopted, then again at this rate only for late joiners (a viewer, a recorder
    # joining a running stack): they change only with a new plan, and a 1000-pose path every 200 ms was most of a
    # log's bytes and decoding time.
    rate_hz: float = 1.0
    dt: float = 0.01  # trajectory sampling step [s]


@dataclass
class ControlConfig:
    rate_hz: float = 50.0
    # One of stack.core.controllers.CONTROLLERS: approx_linearization, nonlinear, io_linearization (track the
    # planned trajectory), cartesian, posture (regulate to the planned goal).
    controller: str = "posture"
    # Gains per controller, merged over the chapter's (see `trundle controllers`), e.g. {nonlinear = {k2 = 2.0}}.
    params: dict[str, Any] = field(default_factory=dict)
    goal_tolerance: float = 0.01  # [m] position tolerance at which a regulator's goal counts as reached
    heading_tolerance: float = math.radians(1.0)  # [rad]
    stale_periods: int = 3  # commands go to zero after this many periods without odometry
    # Odometry stamped longer ago than this by the wall clock is stale too: the measurement path (bus, bridge,
    # localization) is behind, and acting on it would drive blind [s]. The default is the motor controllers' watchdog
    # timeout: a pose older than the longest gap the firmware lets a wheel run without a command is not acted on
    # (after a stall, the backlog of old odometry then moves nothing). 0 turns the check off (to drive from a replayed
    # log, whose odometry carries the stamps of its day).
    max_odometry_age: float = 0.2


@dataclass
class ScenarioConfig:
    goal: list[float] = field(default_factory=lambda: [2.0, 1.0, math.pi / 2])  # [x m, y m, theta rad]
    timeout: float = 40.0  # give up after this long [s]
    settle_time: float = 0.5  # stay reached this long before stopping [s]


LAUNCHED = ("record", "view", "emu", "bridge", "localization", "planning", "control")  # `trundle run`'s components
REALTIME_LOOP = ("bridge", "localization", "control")  # sensing to actuation: on one computer, with the bus
PROFILES_DIR = Path(__file__).parent / "profiles"  # `--role NAME`: NAME.toml, a config applied under --config
ROLES = ("all", "robot", "base")


@dataclass
class LauncherConfig:
    # The components `trundle run` restarts when one dies mid-run (ROS 2 launch's respawn), by command name. The
    # emulator stands for the motor controllers, so it is not restarted by default: a board that dies is a fault to
    # see. A restarted recorder or viewer writes a new file beside the first (run.1.mcap, run.1.rrd): what the first
    # wrote stays.
    respawn: list[str] = field(default_factory=lambda: ["record", "view", "bridge", "localization", "planning",
                                                        "control"])
    respawn_delay: float = 0.5  # [s] before the first restart of a component; doubles with each further restart
    respawn_max_delay: float = 8.0  # [s] bound of that backoff
    max_respawns: int = 5  # restarts per component and run; a death after that ends the run as a failure
    # The components this host runs, from LAUNCHED (`trundle run --role robot|base` ships two sets, trundle/profiles).
    # The real-time loop (bridge, localization, control) stays together on one computer: never across a link.
    components: list[str] = field(default_factory=lambda: list(LAUNCHED))
    # true: send the goal (or the scenario) and end the run when it is reached; false: start the components and serve
    # until stopped (SIGINT/SIGTERM), as a robot does whose goals come from a base station.
    drive: bool = True


@dataclass
class RealtimeConfig:
    # SCHED_FIFO priority (1-99) of the processes on the real-time path: the emulator (which stands for hardware), the
    # bridge, localization and control, on every thread once the process is ready (`trundle.realtime`), so an input
    # is handled the moment it arrives whatever else the computer does. Planning (a plan can take seconds) and the
    # tools keep normal scheduling.
    # Needs root or an rtprio limit (limits.conf, `ulimit -r`); without one a process says so once and runs normally.
    # The kernel keeps 5 % of each CPU for normal tasks (sched_rt_runtime_us). 0 = normal scheduling everywhere.
    priority: int = 20
    # The CPUs the processes on the real-time path are pinned to, together, once ready (priority or not): indexes
    # into the CPUs the process may run on (os.sched_getaffinity), negative ones counting from the last; [] (the
    # default) = not pinned. Sharing one CPU, each hand-over of the loop (emulator -> bridge -> localization ->
    # control -> bridge) wakes a process on the CPU it ran on, with its data in that CPU's cache: 10 % less CPU,
    # measured. But the loop then has nowhere else to go: on a virtual machine whose hypervisor takes that CPU away
    # (steal), or with the emulator beside it flooded with frames, the whole loop stalls. For a dedicated on-board
    # computer, [-1] (the last CPU) leaves the others to everything else.
    cpus: list[int] = field(default_factory=list)


@dataclass
class RouterConfig:
    # `trundle router`: a Zenoh router (a router-mode session of eclipse-zenoh) that sessions on other hosts reach,
    # e.g. the robot and its base station. Loopback by default; an address other machines reach needs allow_remote.
    listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:7448"])
    # Other routers to connect to (a chain of routers between sites).
    connect: list[str] = field(default_factory=list)
    allow_remote: bool = False
    # The folder `trundle certs` wrote: with it the router's tls/ endpoints take only sessions that present a
    # certificate of its CA (mutual TLS), it presents DIR/<identity>.crt itself, and access control is on: denied
    # unless allowed, each process of a robot (CN <namespace>.<process>, the namespaces listed in robots) may publish
    # only the topics it owns, a base (CN in bases) only goals, reference paths and plans (`trundle.acl`).
    # "" = plain links, no access control.
    certs: str = ""
    identity: str = "router"
    robots: list[str] = field(default_factory=lambda: ["robot"])
    bases: list[str] = field(default_factory=lambda: ["base"])


@dataclass
class Config:
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    router: RouterConfig = field(default_factory=RouterConfig)
    can: CanConfig = field(default_factory=CanConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    odrive: OdriveConfig = field(default_factory=OdriveConfig)
    emulator: EmulatorConfig = field(default_factory=EmulatorConfig)
    bridge: BridgeConfig = field(default_factory=BridgeConfig)
    localization: LocalizationConfig = field(default_factory=LocalizationConfig)
    planning: PlanningConfig = field(default_factory=PlanningConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)
    launcher: LauncherConfig = field(default_factory=LauncherConfig)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)


def _merge(obj: Any, values: dict[str, Any], where: str) -> Any:
    """Return a copy of dataclass `obj` with `values` applied, type-checked against the defaults."""
    known = {f.name: f for f in dataclasses.fields(obj)}
    changes: dict[str, Any] = {}
    for key, value in values.items():
        path = f"{where}.{key}" if where else key
        if key not in known:
            raise ConfigError(f"unknown config key '{path}'; known keys here: {', '.join(sorted(known))}")
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, dict):
                raise ConfigError(f"config '{path}' is a section; give a table, not {value!r}")
            changes[key] = _merge(current, value, path)
        else:
            changes[key] = _coerce(current, value, path)
    return dataclasses.replace(obj, **changes)


def _coerce(current: Any, value: Any, path: str) -> Any:
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"config '{path}' must be true or false, got {value!r}")
        return value
    if isinstance(current, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config '{path}' must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"config '{path}' must be finite, got {value!r}")
        return float(value)
    if isinstance(current, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config '{path}' must be an integer, got {value!r}")
        return value
    if isinstance(current, str):
        if not isinstance(value, str):
            raise ConfigError(f"config '{path}' must be a string, got {value!r}")
        return value
    if isinstance(current, list):
        if not isinstance(value, list):
            raise ConfigError(f"config '{path}' must be a list, got {value!r}")
        return value
    if isinstance(current, dict):
        if not isinstance(value, dict):
            raise ConfigError(f"config '{path}' must be a table, got {value!r}")
        return _deep_merge(current, value)
    return value


def _deep_merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    """Tables merge key by key (so --set planning.params.chained.transform=11.23 keeps the other planners')."""
    out = dict(base)
    for key, value in extra.items():
        out[key] = _deep_merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def _parse_override(text: str) -> tuple[list[str], Any]:
    if "=" not in text:
        raise ConfigError(f"--set expects section.key=value, got '{text}'")
    key, raw = text.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # bare strings need no quotes on the command line
    return key.strip().split("."), value


def role_profile(role: str) -> dict[str, Any]:
    """The shipped profile of a deployment role (trundle/profiles/ROLE.toml) as a config table; {} for "all"."""
    if role == "all":
        return {}
    if role not in ROLES:
        raise ConfigError(f"role must be one of {', '.join(ROLES)}, got '{role}'")
    return tomllib.loads((PROFILES_DIR / f"{role}.toml").read_text())


def load_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = (),
                base: dict[str, Any] | None = None) -> Config:
    """Defaults, then `base` (a whole config as `Config.to_dict` gives it, e.g. one recorded in a log), then the TOML
    file at `path` (if any), then each `section.key=value` override."""
    cfg = Config() if base is None else _merge(Config(), base, "")
    if path is not None:
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text())
        except FileNotFoundError:
            raise ConfigError(f"config file '{p}' not found") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config file '{p}' is not valid TOML: {exc}") from None
        cfg = _merge(cfg, data, "")
    for text in overrides:
        keys, value = _parse_override(text)
        nested: dict[str, Any] = {keys[-1]: value}
        for k in reversed(keys[:-1]):
            nested = {k: nested}
        cfg = _merge(cfg, nested, "")
    validate(cfg)
    return cfg


def validate(cfg: Config) -> None:
    """Raise ConfigError, saying what to set, for the first setting that cannot work."""
    _validate_network(cfg)
    _validate_tls(cfg)
    _validate_ranges(cfg)
    _validate_timing(cfg)
    _validate_launcher(cfg)
    _validate_robot(cfg)
    _validate_choices(cfg)
    _validate_poses(cfg)


def _validate_network(cfg: Config) -> None:
    """Zenoh and the router: a mode that can work, and loopback unless remote access is meant."""
    if cfg.zenoh.mode not in ("peer", "client"):
        raise ConfigError(f"zenoh.mode must be peer or client, got '{cfg.zenoh.mode}'")
    if cfg.zenoh.mode == "client" and not cfg.zenoh.connect:
        raise ConfigError("zenoh.mode = client needs a router to join: set zenoh.connect, e.g. "
                          '["tcp/127.0.0.1:7448"] (`trundle router`)')
    if not cfg.zenoh.allow_remote and not is_loopback_endpoint(cfg.zenoh.endpoint):
        raise ConfigError(f"zenoh.endpoint '{cfg.zenoh.endpoint}' is not on loopback: every process of the stack "
                          "would listen where other machines reach it; set zenoh.allow_remote = true if that is meant")
    if not cfg.router.listen:
        raise ConfigError("router.listen is empty: a router needs an endpoint to listen on, e.g. tcp/127.0.0.1:7448")
    for endpoint in cfg.router.listen:
        if not cfg.router.allow_remote and not is_loopback_endpoint(endpoint):
            raise ConfigError(f"router.listen '{endpoint}' is not on loopback: the router would accept sessions from "
                              "other machines; set router.allow_remote = true if that is meant")


def _validate_ranges(cfg: Config) -> None:
    """Every quantity that must be positive, or at least zero where 0 turns a check off."""
    positive = {
        "robot.wheel_radius": cfg.robot.wheel_radius,
        "robot.wheel_separation": cfg.robot.wheel_separation,
        "robot.gear_ratio": cfg.robot.gear_ratio,
        "robot.encoder_cpr": cfg.robot.encoder_cpr,
        "robot.max_wheel_speed": cfg.robot.max_wheel_speed,
        "robot.max_linear_speed": cfg.robot.max_linear_speed,
        "robot.max_angular_speed": cfg.robot.max_angular_speed,
        "emulator.rate_hz": cfg.emulator.rate_hz,
        "odrive.watchdog_timeout": cfg.odrive.watchdog_timeout,
        "odrive.heartbeat_period": cfg.odrive.heartbeat_period,
        "odrive.encoder_period": cfg.odrive.encoder_period,
        "bridge.command_rate_hz": cfg.bridge.command_rate_hz,
        "bridge.command_timeout": cfg.bridge.command_timeout,
        "bridge.startup_timeout": cfg.bridge.startup_timeout,
        "bridge.pair_window": cfg.bridge.pair_window,
        "emulator.ground_truth_rate_hz": cfg.emulator.ground_truth_rate_hz,
        "control.stale_periods": cfg.control.stale_periods,
        "bridge.bus_silence_timeout": cfg.bridge.bus_silence_timeout,
        "localization.rate_hz": cfg.localization.rate_hz,
        "localization.left_radius_scale": cfg.localization.left_radius_scale,
        "localization.right_radius_scale": cfg.localization.right_radius_scale,
        "localization.separation_scale": cfg.localization.separation_scale,
        "planning.rate_hz": cfg.planning.rate_hz,
        "control.rate_hz": cfg.control.rate_hz,
        "control.goal_tolerance": cfg.control.goal_tolerance,
        "control.heading_tolerance": cfg.control.heading_tolerance,
        "localization.resume_within": cfg.localization.resume_within,
        "launcher.respawn_delay": cfg.launcher.respawn_delay,
        "launcher.respawn_max_delay": cfg.launcher.respawn_max_delay,
    }
    for name, value in positive.items():
        if not value > 0:
            raise ConfigError(f"config '{name}' must be > 0, got {value}")
    for name, value in (("control.max_odometry_age", cfg.control.max_odometry_age),
                        ("localization.max_future_stamp", cfg.localization.max_future_stamp),
                        ("bridge.max_frame_lag", cfg.bridge.max_frame_lag),
                        ("bridge.mirror_period", cfg.bridge.mirror_period),
                        ("zenoh.await_subscribers", cfg.zenoh.await_subscribers)):
        if not value >= 0:
            raise ConfigError(f"config '{name}' must be >= 0 (0 turns it off), got {value}")


def _validate_timing(cfg: Config) -> None:
    """The timeouts that must nest for the watchdogs and the pairing of frames to work."""
    if not cfg.bridge.command_timeout < cfg.odrive.watchdog_timeout:
        raise ConfigError(f"bridge.command_timeout ({cfg.bridge.command_timeout} s) must be below "
                          f"odrive.watchdog_timeout ({cfg.odrive.watchdog_timeout} s): the bridge keeps feeding the "
                          "watchdog for command_timeout after control stops, so the watchdog could never trip first")
    if not cfg.bridge.pair_window < cfg.odrive.encoder_period:
        raise ConfigError(f"bridge.pair_window ({cfg.bridge.pair_window} s) must be below odrive.encoder_period "
                          f"({cfg.odrive.encoder_period} s): frames of two samples would pair as one")


def _validate_launcher(cfg: Config) -> None:
    """The components `trundle run` starts and restarts."""
    comps = cfg.launcher.components
    if not comps or len(set(comps)) != len(comps) or any(n not in LAUNCHED for n in comps):
        raise ConfigError(f"launcher.components {comps}: a non-empty list of distinct names from "
                          f"{', '.join(LAUNCHED)}")
    loop = [n for n in REALTIME_LOOP if n in comps]
    if loop and len(loop) != len(REALTIME_LOOP):
        raise ConfigError(f"launcher.components has {', '.join(loop)} but not all of {', '.join(REALTIME_LOOP)}: "
                          "the real-time loop runs on one computer, never across a link (--role robot runs it)")
    unknown = [n for n in cfg.launcher.respawn if n not in LAUNCHED]
    if unknown:
        raise ConfigError(f"launcher.respawn names {unknown}: the components are {', '.join(LAUNCHED)}")
    if cfg.launcher.max_respawns < 0:
        raise ConfigError(f"launcher.max_respawns must be >= 0 (0: never restart), got {cfg.launcher.max_respawns}")


def _validate_robot(cfg: Config) -> None:
    """The two axes' CAN node ids and mount directions."""
    if cfg.robot.left.node_id == cfg.robot.right.node_id:
        raise ConfigError("robot.left.node_id and robot.right.node_id must differ")
    for side in (cfg.robot.left, cfg.robot.right):
        if not 0 <= side.node_id <= 0x3F:
            raise ConfigError(f"CAN node id {side.node_id} out of range 0..63")
        if side.direction not in (1, -1):
            raise ConfigError(f"wheel direction must be 1 or -1, got {side.direction}")


def _validate_choices(cfg: Config) -> None:
    """Settings that name one of a few choices, or a bounded integer."""
    if cfg.localization.method not in ("euler", "rk2", "exact"):
        raise ConfigError(f"localization.method must be euler, rk2 or exact, got '{cfg.localization.method}'")
    if not all(type(c) is int for c in cfg.realtime.cpus):
        raise ConfigError(f"realtime.cpus must be a list of CPU indexes (integers, negative from the last), e.g. [-1]; "
                          f"got {cfg.realtime.cpus!r}")
    if not 0 <= cfg.realtime.priority <= 99:
        raise ConfigError(f"realtime.priority must be 0 (off) or a SCHED_FIFO priority 1..99, "
                          f"got {cfg.realtime.priority}")
    if cfg.bridge.rearm not in ("watchdog", "never"):
        raise ConfigError(f"bridge.rearm must be watchdog or never, got '{cfg.bridge.rearm}'")
    if cfg.bridge.input_mode not in ("PASSTHROUGH", "VEL_RAMP"):
        raise ConfigError(f"bridge.input_mode must be PASSTHROUGH or VEL_RAMP, got '{cfg.bridge.input_mode}'")
    if not 0.0 < cfg.planning.headroom <= 1.0:
        raise ConfigError(f"planning.headroom must be in (0, 1], got {cfg.planning.headroom}")
    if not cfg.planning.dt > 0:
        raise ConfigError("planning.dt must be > 0")


def _validate_poses(cfg: Config) -> None:
    """The configured poses: [x, y, theta] in m, m, rad, finite."""
    for name, pose in (("scenario.goal", cfg.scenario.goal), ("emulator.initial_pose", cfg.emulator.initial_pose),
                       ("localization.initial_pose", cfg.localization.initial_pose)):
        if len(pose) != 3 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in pose):
            raise ConfigError(f"config '{name}' must be [x, y, theta] (m, m, rad), got {pose!r}")



def tls_files(certs: str, identity: str) -> tuple[str, str, str]:
    """The CA, certificate and key of `identity` in the folder `certs` (absolute), checked when a session is about to
    use them, not at load (a log's recorded config names files of the machine it was recorded on)."""
    files = tuple(str((Path(certs) / f).resolve()) for f in ("ca.crt", f"{identity}.crt", f"{identity}.key"))
    missing = [f for f in files if not Path(f).is_file()]
    if missing:
        ns, dot, _process = identity.partition(".")
        how = f"--robot {ns}" if dot else f"--role {identity}"  # a robot process's: one per process of robot NS
        raise ConfigError(f"{', '.join(missing)} missing; make them with `trundle certs {certs} {how}` (with every "
                          "other robot and role, in one call: one CA signs them all)")
    return files[0], files[1], files[2]


def _validate_tls(cfg: Config) -> None:
    """Certificates named wherever TLS is asked for."""
    z, r = cfg.zenoh, cfg.router
    own = [z.endpoint] if z.mode == "peer" else []  # a client listens nowhere
    tls_links = [e for e in [*own, *z.connect] if e.startswith(("tls/", "quic/"))]
    if tls_links and not z.certs:
        raise ConfigError(f"zenoh endpoints {tls_links} are TLS: set zenoh.certs to the folder `trundle certs DIR` "
                          "wrote, and zenoh.identity to the certificate a process presents "
                          "({namespace}.{component}, base)")
    for section, certs, identity in (("zenoh", z.certs, z.identity), ("router", r.certs, r.identity)):
        if not certs:
            continue
        if not identity:
            raise ConfigError(f"{section}.certs is set but {section}.identity is empty: name the certificate this "
                              f"host presents, DIR/<identity>.crt (e.g. {{namespace}}.{{component}}, base, router)")
        try:
            identity.format(namespace="n", component="c")
        except (KeyError, IndexError, ValueError):
            raise ConfigError(f"{section}.identity '{identity}': only {{namespace}} and {{component}} may stand in "
                              "it") from None
    if r.certs:
        if not any(e.startswith(("tls/", "quic/")) for e in r.listen):
            raise ConfigError(f"router.certs is set but router.listen {r.listen} has no tls/ endpoint: a plain one "
                              "would take sessions with no certificate, e.g. tls/127.0.0.1:7448")
        names = [*r.robots, *r.bases]
        if not r.robots or not r.bases or len(set(names)) != len(names) or not all(names):
            raise ConfigError(f"router.robots {r.robots} and router.bases {r.bases} must be non-empty lists of "
                              "distinct names (the robots' namespaces, the bases' certificate CNs)")
