"""sim: the virtual sea trial.

Where the sea and the devices stand: vessel motion (turns, waves, sideslip,
current), sensor error models kept as truth, scenario presets in TOML, and the
devices' wire formats for testing the recorder.

    >>> import sim
    >>> result = sim.simulate("tokyo-bay", seed=1, duration_s=900)   # numpy arrays
    >>> sim.write_trial(result, "trial.mcap")                           # MCAP dataset

Modules: ``scenario`` (TOML scenarios), ``motion`` (truth trajectory),
``noise`` (random processes), ``sensors`` (error models), ``simulate``
(SimResult), ``writer`` (MCAP), ``wire`` (NMEA sentences and IMU frames).
See docs/sim.md.
"""

from __future__ import annotations

from sim.errors import ScenarioError, SimError
from sim.scenario import Scenario, load_scenario
from sim.simulate import SimResult, simulate
from sim.writer import write_trial, write_trial_set


def trial_wire(result):
    """Each device's wire output for a SimResult (see :func:`sim.wire.trial_wire`)."""
    from sim.wire import trial_wire as _tw

    return _tw(result)


__all__ = ["Scenario", "ScenarioError", "SimError", "SimResult", "load_scenario", "simulate", "trial_wire", "write_trial", "write_trial_set"]
