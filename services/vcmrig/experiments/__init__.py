"""Experiment procedures on a running stack (never inside the loop), and their analysis.

The procedures talk to the stack through :class:`~vcmrig.experiments.stack.Stack` (run a move and
capture its samples, an open-loop ramp, an excitation, the compensation flags, a worker process
for heavy computation), whose move procedures are written once; the API drives it over its
Zenoh session and live state and keeps the job queue (:mod:`vcmrig.api.experiments`), the
command line (``vcmrig experiment``) over plain Zenoh (:mod:`~vcmrig.experiments.zenoh_stack`).
The analysis is pure (numpy, the core, :mod:`vcmrig.frf`) and runs as well on records from
elsewhere.

:mod:`~vcmrig.experiments.friction`
    The paper's friction characterisation (§II, Fig. 2), planned and analysed by
    :mod:`vcmrig.core.friction`:

    * *breakaway both ways*, as in the paper ("an open-loop constant control signal ... until it
      just starts to move"): an open-loop command ramp (``controller/request/openloop``) from
      rest in each direction until the axis has moved a few encoder counts; the command at
      motion onset, fitted from the recorded trace, gives the breakaway (static) force
      ``Ka Kf |u_onset|``;
    * *constant-velocity sweep*: trapezoid moves at each speed, both ways; the steady-state window
      of each gives a point (v, Ka Kf u); :func:`~vcmrig.core.friction.fit_friction` fits the
      Coulomb levels (per direction) and the total damping c, and ``b = c - Ka Kf Kbemf``.

    The compensation is switched off during the runs (and restored), so ``u`` is the PID output
    holding the axis at constant velocity. Result: the Fig. 2 data (force vs velocity points and
    fitted lines), the fit, the breakaway levels and, on the emulator, the truth to compare with.

:mod:`~vcmrig.experiments.ab`
    The same move sequence with compensation off then on (or estimator A then B, or the
    continuous feedforward then the exact discrete-model inverse with the integrator release):
    both metric sets per move and their means, after a pre-check on the in-process loop.

:mod:`~vcmrig.experiments.frequency`
    Frequency response (:mod:`vcmrig.frf`): ``source="live"`` sends one ``excitation`` move
    (``profile="excitation"``, the signal of :mod:`vcmrig.core.excitation` added to the reference
    or the command while the axis holds where it is) and estimates P, S, T from the captured
    ``controller/status`` samples; ``source="simulation"`` runs the same excitation on the
    in-process loop built from the settings. The compensation is off during a live run
    unless asked (restored afterwards). Result: measured and model Bode data with coherence,
    predicted (python-control, from the identified model) and measured margins and bandwidth,
    and on the emulator the deviation of the measured plant from the true G(z).

:mod:`~vcmrig.experiments.sequence`
    A move sequence (steps with dwells, repeated; or a shipped scenario's moves): one result row
    per move and the cycle statistics against limits.

A run during which the rig applied a command ``STALL_AGE`` or more samples old
(``command_age`` of ``controller/status``: a stall of the host, not a property of the plant) is
listed in the result's ``disturbed`` (it is not repeated: the rig pauses emulated time through a
host stall longer than half its watchdog, so a stall cannot coast the axis on a stale command).
"""
