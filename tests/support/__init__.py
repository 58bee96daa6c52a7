"""Helpers the tests share: processes (`procs`), logs (`logs`) and network-namespace hosts (`hosts`), so that a test
module need not import them from another test module."""
