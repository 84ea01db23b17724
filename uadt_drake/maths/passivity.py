"""Time-domain passivity observer and controller for the force feedback (surgeon side).

Hannaford and Ryu, "Time-domain passivity control of haptic interfaces", IEEE Trans. Robotics
and Automation 18(1), 2002: a one-port network is passive when the energy that has flowed into
it never goes negative; the *passivity observer* (PO) adds up that energy from the port's
sampled force and velocity, and the *passivity controller* (PC), a variable damper at the port,
dissipates exactly what the PO finds missing, the moment it is missing.

Here the one-port is everything behind the Omega.7's handle: the LCM link and its delay, the
patient-side Diagram and its feedback law (uadt_drake/systems/haptic_feedback.py). Its port
variables, both in {in}: the handle velocity v (what the hand imposes: impedance causality)
and the force f that the device applies to the hand. The power flowing from the hand into the
network is -f.v (a device pushing against the motion absorbs energy from the hand), so

    PO:  E[n] = E[n-1] - dt f[n].v[n],   E[0] = 0;   passive while E[n] >= 0.     (J)

A delay makes the feedback active: the force returned at n was computed from where the hand
was a round trip ago, and over a cycle of oscillation the spring then gives back more than it
took. The PC, for impedance causality (the paper's eq. for the series PC at an admittance
input), when the step would leave E[n] < 0:

    alpha[n] = -E_obs[n] / (dt |v[n]|^2),   f'[n] = f[n] - alpha[n] v[n]

with E_obs[n] = E[n-1] - dt f[n].v[n]; then E[n] = E_obs[n] + dt alpha[n] |v[n]|^2 = 0. alpha is
capped at ``max_damping`` (100 N·s/m by default, below m/dt = 300 N·s/m for the 0.3 kg of handle
and hand at 1 kHz, where a sampled damper itself goes unstable) and the force at ``max_force``;
whatever the caps leave undissipated stays in E[n] (negative) and is taken as soon as there is
velocity to take it with. With the caps E[n] can therefore sit a little below zero: about
-1.5 mJ against a delayed 1500 N/m wall with 40 ms of delay (tests/test_haptic_feedback.py),
where it falls to -0.78 J without the PC. Below ``min_speed`` there is no motion to damp and
nothing flows, so nothing is done.

Stored energy. The PO cannot tell energy the network has dissipated from energy it holds and
may give back: the feedback spring's K |e|^2 / 2 counts as "absorbed", and a delayed spring can
spend that credit on oscillation before E reaches zero (at 20 ms the handle then bounces for a
second or more). The patient side knows what its spring holds and sends it (``stored_energy``
of lcmt_haptic_feedback, one link delay old); the PC keeps E[n] >= W_stored instead of >= 0,
which is passivity with that storage function (energy in >= energy now stored), and the
energy the spring gives back is then never more than it took. Because the reference arrives a
link delay late, the floor is the largest W_stored reported over the last 0.25 s
(uadt_drake.drivers.haptic_link.REFERENCE_WINDOW, longer than the round trips tested): a late reference
cannot then let the spring hand back energy it no longer holds.

Measured in closed loop (``python -m uadt_drake.validation.feedback_delay``): with the PC the
handle settles at 0, 20 and 100 ms one-way delay (a residual oscillation of about 1-2 mm/s rms,
0.1 mm, stays at 20 ms over 5 s); without it, at 100 ms, it bounces by centimetres against the
force cap and E keeps falling.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np


@dataclasses.dataclass
class PassivityStep:
    """One step's result."""
    force: np.ndarray
    """(3,) the force to render (N, in {in})."""
    energy: float
    """E[n] after this step (J)."""
    alpha: float
    """The PC's damping this step (N·s/m); 0 when the PO found nothing to dissipate."""


class PassivityController:
    """The PO and PC for the translational feedback of one device (see the module docstring).

    Args:
        period: dt, the rate at which the force is rendered (s). Only the default: ``step``
            takes the actual interval.
        max_force: the force cap (N).
        max_damping: the PC's largest damping (N·s/m).
        min_speed: below this handle speed (m/s) the PC does nothing.
        enabled: False observes only (the PO without the PC).
    """

    def __init__(self, *, period: float = 0.001, max_force: float = 3.0, max_damping: float = 100.0,
                 min_speed: float = 1e-4, enabled: bool = True):
        for name, value in (("period", period), ("max_force", max_force), ("max_damping", max_damping),
                            ("min_speed", min_speed)):
            if not value > 0:
                raise ValueError(f"PassivityController: {name} must be > 0, got {value}")
        self.period = float(period)
        self.max_force = float(max_force)
        self.max_damping = float(max_damping)
        self.min_speed = float(min_speed)
        self.enabled = bool(enabled)
        self.energy = 0.0
        self.min_energy = 0.0

    def step(self, force, velocity, dt: float | None = None, stored: float = 0.0) -> PassivityStep:
        """The force to render for the requested ``force`` at handle ``velocity`` (both in {in});
        ``stored``: the energy the network reports holding (J), kept as the floor of E."""
        dt = self.period if dt is None else float(dt)
        f = np.array(force, dtype=float)
        v = np.asarray(velocity, dtype=float)
        norm = math.sqrt(float(f.dot(f)))
        if norm > self.max_force:
            f *= self.max_force / norm
        e_obs = self.energy - dt * float(f.dot(v)) - max(0.0, float(stored))
        alpha = 0.0
        vv = float(v.dot(v))
        if self.enabled and e_obs < 0.0 and vv > self.min_speed ** 2:
            alpha = min(-e_obs / (dt * vv), self.max_damping)
            f = f - alpha * v
            norm = math.sqrt(float(f.dot(f)))
            if norm > self.max_force:
                f *= self.max_force / norm
        self.energy -= dt * float(f.dot(v))
        self.min_energy = min(self.min_energy, self.energy)
        return PassivityStep(force=f, energy=self.energy, alpha=alpha)
