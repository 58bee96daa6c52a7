"""What `trundle run` starts beside the stack (launcher, recorder, viewer), the Zenoh router that joins hosts, and the
TLS certificates a deployment runs with."""
