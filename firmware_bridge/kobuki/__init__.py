"""Kobuki (TurtleBot 2) over serial: the 0xAA 0x55 packet protocol and the backend."""
