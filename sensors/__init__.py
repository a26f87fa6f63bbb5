"""Sensor streams and recorders for mixip (interfaces land with the sensor work)."""
