"""The test suite (`make test`): unit tests first, then the end-to-end tests of the real processes (tests/conftest.py
orders them); shared helpers in `tests/support/`, the SocketCAN suite in `tests/vcan/`."""
