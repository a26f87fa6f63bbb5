"""Simulated scenes for mixip (interfaces land with the simulator work)."""
