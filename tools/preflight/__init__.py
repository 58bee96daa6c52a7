"""Before a real CAN bus is armed: `trundle can check` (nodes heard, axis states, errors, rates) and the proof that
each controller's watchdog stops its wheel (`trundle can prove-watchdog`)."""
