"""MCAP logs: the reading and writing library (`mcap_log`, `log_columns`) and the commands over a log (`trundle log`,
`trundle replay`, `trundle resim`)."""
