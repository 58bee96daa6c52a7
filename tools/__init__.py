"""Launcher, MCAP recorder and Rerun viewer."""
