"""`BaseImperfection`: how the simulated base differs from the host's model of it, drawn per episode.

A real skid-steer base is not the robot file: its effective track differs from the nominal one, the floor takes part
of every turn and some of every move, the encoders and the gyro are noisy and feedback arrives with jitter. A sim
whose base is ideal hands the gate a map placed with perfect odometry, and every closed-loop check on it passes for a
reason the robot will not have. The closed-loop sim (`run --source sim`, `make demo`) and `bench/safety.py` draw one
of these per episode from the seed.
"""

from __future__ import annotations

import random
from dataclasses import asdict, dataclass

from firmware_bridge.sim.agilex import AgilexSimFirmware


@dataclass(frozen=True)
class BaseImperfection:
    """The true base of one episode: track, slip fractions, encoder and rate noise, feedback jitter."""

    true_track_m: float
    slip_linear: float  # fraction of commanded forward motion the floor takes
    slip_angular: float  # fraction of commanded turning the floor takes (skid steer: most)
    odom_noise_m: float  # std of wheel-travel noise per 20 ms firmware step
    rate_noise_radps: float  # std of the noise on the body rate the base reports
    feedback_jitter_s: float  # each feedback interval is the period +- uniform(this)

    @classmethod
    def draw(cls, rng: random.Random, host_track_m: float) -> BaseImperfection:
        """True track within 5 % of the robot file's, slip 0-5 % forward and 5-20 % turning, 0.5 mm of wheel noise
        per step, 0.01 rad/s of rate noise, 4 ms of feedback jitter."""
        return cls(true_track_m=round(host_track_m * rng.uniform(0.95, 1.05), 4),
                   slip_linear=round(rng.uniform(0.0, 0.05), 3), slip_angular=round(rng.uniform(0.05, 0.2), 3),
                   odom_noise_m=0.0005, rate_noise_radps=0.01, feedback_jitter_s=0.004)

    @classmethod
    def for_seed(cls, seed: int, host_track_m: float) -> BaseImperfection:
        """The episode's base for a sim seed (the same seed, the same base)."""
        return cls.draw(random.Random(7000 + seed), host_track_m)

    def firmware(self, channel: str, seed: int) -> AgilexSimFirmware:
        """An AgileX sim firmware (not started) that moves and reports like this base."""
        firmware = AgilexSimFirmware(channel=channel, interface="virtual", track_m=self.true_track_m,
                                     jitter_s=self.feedback_jitter_s, seed=seed)
        firmware.set_slip(linear=self.slip_linear, angular=self.slip_angular)
        firmware.set_noise(self.odom_noise_m, rate_noise_radps=self.rate_noise_radps)
        return firmware

    def as_dict(self) -> dict:
        return asdict(self)

    def describe(self, host_track_m: float) -> str:
        return (f"true track {self.true_track_m:.3f} m (robot file {host_track_m:.3f} m), slip "
                f"{100 * self.slip_linear:.1f} % forward / {100 * self.slip_angular:.1f} % turning, wheel noise "
                f"{1e3 * self.odom_noise_m:.1f} mm per step, rate noise {self.rate_noise_radps} rad/s, feedback "
                f"jitter {1e3 * self.feedback_jitter_s:.0f} ms")
