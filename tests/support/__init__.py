"""Helpers the tests share, so that no test module imports another: processes (`procs`), one process under test
(`nodes`), a whole `trundle run` under test (`stack_run`), ODrive heartbeats on a bus (`heartbeats`), logs (`logs`),
network-namespace hosts (`hosts`) and the VM the SocketCAN tests run in (`vcan_vm`)."""
