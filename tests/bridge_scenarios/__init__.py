"""Fault, freeze, load, guard and heading scenarios against the simulated firmwares (`firmware_bridge.sim`): shared
by the bridge tests, which assert bounds, and `bench.bridge`, which reports distributions. Kept out of the product
package so a robot install carries the simulated firmwares (`--sim`) but not the test rigs."""
