"""`trundle`: one console script, one subcommand per component or tool.

Each component runs as its own OS process: `trundle run` starts them as `trundle <component>` children.
"""

from __future__ import annotations

import importlib
import os
import sys

COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("tools.runtime.launcher",
            "launch the whole stack against the emulator, drive a scenario, record and view it"),
    "emu": ("firmware_emu.node", "two-axis ODrive motor controller emulator with the vehicle plant"),
    "bridge": ("bridge.node", "CAN <-> Zenoh bridge for the two ODrive axes"),
    "localization": ("stack.localization", "wheel odometry from encoder ticks -> nav_msgs/Odometry"),
    "planning": ("stack.planning", "goal or reference path -> planned trajectory and path (section 11.5)"),
    "control": ("stack.control", "the configured controller of section 11.6 -> wheel speed commands"),
    "report": ("tools.analysis.report",
               "regenerate the chapter's simulation figures with verdicts, pure and closed loop"),
    "plan": ("tools.analysis.plan_cli", "plan one path offline with any planner of section 11.5, print it, draw it"),
    "record": ("tools.runtime.recorder", "record every Zenoh message of the robot and sim namespaces to MCAP"),
    "replay": ("tools.logs.replay",
               "republish a recorded MCAP on Zenoh (or its raw CAN frames onto a bus) at any speed"),
    "resim": ("tools.logs.resim", "re-run localization or control on a log's recorded inputs and diff the outputs"),
    "can": ("tools.preflight.can_check",
            "CAN bus preflight (check: nodes heard, axis state, errors, rates; refuses to arm)"),
    "log": ("tools.logs.log_cli", "inspect a log (info: topics, counts, rates, gaps) or recover a killed recording"),
    "view": ("tools.runtime.viewer",
             "the live stack or a recorded MCAP in Rerun (.rrd, optional web viewer on 127.0.0.1)"),
    "router": ("tools.runtime.router", "the Zenoh router that joins hosts (robot and base station), on router.listen"),
    "certs": ("tools.runtime.certs",
              "a CA and a certificate per role (router, base, each robot process) for mutual TLS"),
    "topics": ("trundle.topics_cli", "print the table of topics"),
}


# Set before a command's module is imported (rerun reads RUST_LOG once, on import), unless the user set them.
ENV_DEFAULTS: dict[str, dict[str, str]] = {
    # the live viewer's file has no chunk index on purpose (tools.runtime.viewer.open_recording): silence rerun
    "view": {"RUST_LOG": "warn,re_log_encoding::rrd::file_sink=error"},
}


def usage() -> str:
    lines = ["usage: trundle COMMAND [--help] [options]", "", "commands:"]
    lines += [f"  {name:<13} {text}" for name, (_, text) in COMMANDS.items()]
    lines += ["", "Every command takes --config FILE and --set SECTION.KEY=VALUE; see `trundle COMMAND --help`."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if not args or args[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"trundle: unknown command '{name}'\n\n{usage()}", file=sys.stderr)
        return 2
    for key, value in ENV_DEFAULTS.get(name, {}).items():
        os.environ.setdefault(key, value)
    module = importlib.import_module(COMMANDS[name][0])
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
