"""Offline analysis: the chapter's simulation cases (`scenarios`), their report with verdicts (`trundle report`),
one planned path (`trundle plan`) and the figures they draw."""
