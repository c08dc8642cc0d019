"""Optimal experiment design: which trials to record next to tighten the parameters the
data leave loose (docs/design.md)."""
