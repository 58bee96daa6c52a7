"""trundle: the shared ground of every other package, plus the `trundle` CLI.

Config, messages, transport, component, rate, CAN and the ODrive protocol live here, and the stack, the bridge, the
emulator and the tools build on them; the `trundle` CLI (`trundle.cli`) dispatches upward to the processes and tools.
"""

__version__ = "0.1.0"
