"""Template for a real-drive rig backend -- runnable as it stands, on an ideal simulated axis.

Copy this file into your own package, keep the three methods' contracts
(:class:`vcmrig.runtime.backend.RigBackend`) and replace the marked parts with your drive's I/O;
then run the rig with ``[rig] backend = "yourpackage.yourdrive:YourDrive"`` and
``[rig] hardware = true`` (wall-clock watchdog, emulator-only requests refused), and check it with
``vcmrig conformance``. As shipped, ``IdealAxis`` models the mass-damper of the paper's Fig. 3
(G(s) = K/(s(Tm s + 1)) from ``[plant]``, exact per sample, no friction, no noise) behind an
encoder of ``plant.encoder_resolution`` and end stops at ``+-plant.travel``: it passes the
conformance check, which is what a real backend must do too.

Rules a real backend must keep (the rig process handles everything else):

- ``measure`` returns the position latched at the sample instant, in metres, quickly (no
  blocking read longer than a small fraction of a period; read a latched value instead).
- ``advance(u)`` writes the command (volts at the amplifier input) and returns at once; the drive
  holds it until the next call. It is called every sample, with 0 when the rig is in a safe
  state: never ignore a 0.
- ``at_end_stop`` reports a limit switch or the drive's end-stop status.
- Raise nothing for in-range values: an exception in the loop stops the rig (the controller's
  liveliness loss then trips, and the drive keeps its last command: make your drive's own
  watchdog zero its output when commands stop).
"""

from __future__ import annotations

import math

from vcmrig.settings import Settings


class IdealAxis:
    """An ideal voice-coil axis (no friction or noise) behind the rig-backend contract."""

    def __init__(self, settings: Settings) -> None:
        p = settings.plant
        c = p.b + p.ka * p.kf * p.kbemf  # total damping [N s/m]
        if not (c > 0.0 and p.m > 0.0):
            raise ValueError("plant.m and the total damping must be positive")
        self.K = p.ka * p.kf / c  # velocity gain [m/s/V]
        self.Tm = p.m / c  # mechanical time constant [s]
        self.T = settings.rig.T
        self.q = p.encoder_resolution
        self.stop = p.travel
        self.y = 0.0
        self.v = 0.0
        # --- a real drive: open the connection / fieldbus here, enable the amplifier with 0 V
        e = math.exp(-self.T / self.Tm)
        self._e = e
        self._gy = self.Tm * (1.0 - e)
        self._gu = self.K * (self.T - self.Tm * (1.0 - e))

    def measure(self) -> float:
        # --- a real drive: return the latched encoder position in metres
        return round(self.y / self.q) * self.q if self.q > 0 else self.y

    def advance(self, u: float) -> None:
        # --- a real drive: write u to the amplifier and return; the lines below simulate
        y = self.y + self._gy * self.v + self._gu * u
        self.v = self._e * self.v + self.K * (1.0 - self._e) * u
        if y > self.stop or y < -self.stop:
            self.y = max(-self.stop, min(self.stop, y))
            self.v = 0.0
        else:
            self.y = y

    @property
    def at_end_stop(self) -> bool:
        # --- a real drive: a limit switch or the drive's end-stop status
        return abs(self.y) >= self.stop
