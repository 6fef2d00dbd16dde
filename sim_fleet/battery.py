"""The two batteries of the paper's robot: the base (base and arm, ~1.5 h) and the laptop (~3 h)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, kw_only=True)
class BatterySpec:
    # Hours the base battery lasts while roaming (the paper: 1.5 h).
    base_hours: float = 1.5
    # Hours the laptop lasts (the paper: about 3 h).
    computer_hours: float = 3.0
    # Extra base charge each grasp costs (arm motion), as a fraction of a full battery.
    base_per_grasp: float = 0.0005
    # Hours from empty to full on the dock.
    charge_hours: float = 1.0


class Battery:
    """Charge levels in 0..1, brought up to date from the simulated clock whenever read."""

    def __init__(self, spec: BatterySpec, now: float, base: float = 1.0, computer: float = 1.0) -> None:
        self.spec = spec
        self.base = base
        self.computer = computer
        self.docked = False
        self._t = now

    def update(self, now: float) -> None:
        hours = max(0.0, now - self._t) / 3600.0
        self._t = now
        if self.docked:
            gain = hours / self.spec.charge_hours
            self.base = min(1.0, self.base + gain)
            self.computer = min(1.0, self.computer + gain)
        else:
            self.base = max(0.0, self.base - hours / self.spec.base_hours)
            self.computer = max(0.0, self.computer - hours / self.spec.computer_hours)

    def grasped(self) -> None:
        self.base = max(0.0, self.base - self.spec.base_per_grasp)
