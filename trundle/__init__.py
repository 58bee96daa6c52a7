"""trundle: shared infrastructure of the stack, the emulator and the tools (config, messages, transport, CAN)."""

__version__ = "0.1.0"
