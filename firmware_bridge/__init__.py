"""Motion commands to a mobile base over CAN or serial, one safety layer for all backends, simulated firmwares."""
