"""The tools around the robot's processes, one room each: `runtime` (what a run starts: launcher, recorder, viewer,
router, and the certificates a deployment runs with), `logs` (the MCAP log library and the commands over logs:
inspect, recover, replay, resim), `analysis` (the chapter's cases, the report, offline planning, figures) and
`preflight` (checks of a real CAN bus and its controllers before the bridge arms them)."""
