"""Closed-loop simulation harness: true plants, signals, controllers, scenarios, metrics, plots."""
