"""Incremental encoder of one motor and the ODrive-style PLL that estimates its position and speed (pure).

Owns the unbounded integer count (Shadow_Count is its int32 wrap) and the PLL state, sub-stepped so that the discrete
PLL stays stable at the configured bandwidth.
Details: docs/emulator.md#encoder
"""

from __future__ import annotations

import math

TAU = 2.0 * math.pi
INT32_MOD = 1 << 32
INT32_MIN = -(1 << 31)
PLL_MAX_GAIN_STEP = 0.5  # largest pll_kp * h per PLL sub-step


def wrap_int32(value: int) -> int:
    """Two's-complement int32 of an unbounded int (what the firmware's int32 counter holds)."""
    return (value - INT32_MIN) % INT32_MOD + INT32_MIN


def angle_to_counts(angle: float, cpr: int) -> int:
    """floor(theta / (2 pi) * CPR) as an exact int."""
    return math.floor(angle / TAU * cpr)


class Encoder:
    __slots__ = ("_angle", "_gains", "_offset", "_pos", "_substeps", "_vel", "counts", "cpr", "pll_ki", "pll_kp")

    def __init__(self, cpr: int, bandwidth: float, angle: float = 0.0) -> None:
        if cpr <= 0:
            raise ValueError(f"encoder CPR must be > 0, got {cpr}")
        if not bandwidth > 0:
            raise ValueError(f"encoder PLL bandwidth must be > 0 rad/s, got {bandwidth}")
        self.cpr = int(cpr)
        self.pll_kp = 2.0 * bandwidth  # [1/s]
        self.pll_ki = 0.25 * self.pll_kp**2  # [1/s^2]
        self._substeps: dict[float, int] = {}
        self._gains: tuple[float, int, float, float, float, float] | None = None  # (dt, n, h, kp h, ki h, snap)
        self.power_on(angle)

    def power_on(self, angle: float) -> None:
        """Counts restart at 0 at the current shaft angle; the PLL starts at rest (what a reboot does)."""
        self._angle = angle
        self._offset = angle_to_counts(angle, self.cpr)
        self.counts = 0
        self._pos = 0.0  # PLL position [counts]
        self._vel = 0.0  # PLL velocity [counts/s]

    def substeps(self, dt: float) -> int:
        n = self._substeps.get(dt)
        if n is None:
            n = max(1, math.ceil(self.pll_kp * dt / PLL_MAX_GAIN_STEP))
            self._substeps[dt] = n
        return n

    def update(self, angle: float, dt: float) -> None:
        """Sample the shaft angle `angle` [rad] reached after dt [s] and advance the PLL."""
        gains = self._gains
        if gains is None or gains[0] != dt:  # the emulator's dt is fixed: computed once
            n = self.substeps(dt)
            h = dt / n
            kp_h, ki_h = self.pll_kp * h, self.pll_ki * h
            gains = self._gains = (dt, n, h, kp_h, ki_h, 0.5 * ki_h)
        _, n, h, kp_h, ki_h, snap = gains
        floor, cpr, offset = math.floor, self.cpr, self._offset
        start, span = self._angle, angle - self._angle
        pos, vel, counts = self._pos, self._vel, self.counts
        for i in range(1, n + 1):
            sample = angle if i == n else start + span * (i / n)
            counts = floor(sample / TAU * cpr) - offset  # angle_to_counts, inlined: the emulator's hottest line
            pos += h * vel
            delta = counts - floor(pos)
            pos += kp_h * delta
            vel += ki_h * delta
            if abs(vel) < snap:
                vel = 0.0
        self._pos, self._vel, self.counts, self._angle = pos, vel, counts, angle

    @property
    def shadow_count(self) -> int:
        return wrap_int32(self.counts)

    @property
    def count_in_cpr(self) -> int:
        return self.counts % self.cpr

    @property
    def pos_estimate(self) -> float:
        """[motor turns since power-on]"""
        return self._pos / self.cpr

    @property
    def vel_estimate(self) -> float:
        """[motor turns/s]"""
        return self._vel / self.cpr
