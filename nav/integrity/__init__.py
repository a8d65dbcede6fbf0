"""GNSS integrity: a causal monitor of GNSS against the ship's own sensors (``monitor``), run offline over a trial (``offline``)."""

from nav.integrity.monitor import KINDS, Agree, Alarm, Monitor, MonitorConfig
from nav.integrity.offline import IntegrityError, IntegrityResult, run

__all__ = ["KINDS", "Agree", "Alarm", "IntegrityError", "IntegrityResult", "Monitor", "MonitorConfig", "run"]
