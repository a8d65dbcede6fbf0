"""Shared test fixtures: simulated trials, made once per test session.

``sim_trial(scenario="tokyo-bay-clean", seed=1, duration_s=None, ideal=False,
overrides=None) -> pathlib.Path`` simulates and writes an MCAP trial the
first time a combination is asked for and returns the cached file after
that. ``sim_result(...)`` gives the in-memory ``sim.SimResult`` the same way
(no file). ``short_trial`` is the tokyo-bay trial of seed 1 cut to the GNSS
leg plus 15 minutes of the outage (1500 s).

Keep durations short: the 70-minute trial costs about 10 s to simulate and
write on this machine; the short trial about 3 s.
"""

from __future__ import annotations

import json
import pathlib

import pytest

#: GNSS leg (600 s) plus 15 minutes of outage
SHORT_TRIAL_S = 600.0 + 15 * 60.0


def _key(scenario, seed, duration_s, ideal, overrides) -> str:
    return json.dumps([str(scenario), seed, duration_s, bool(ideal), overrides or {}], sort_keys=True, default=str)


class _SimCache:
    def __init__(self, root: pathlib.Path):
        self.root = root
        self.results: dict[str, object] = {}
        self.files: dict[str, pathlib.Path] = {}

    def result(self, scenario="tokyo-bay-clean", seed=1, duration_s=None, ideal=False, overrides=None):
        import sim

        key = _key(scenario, seed, duration_s, ideal, overrides)
        if key not in self.results:
            self.results[key] = sim.simulate(scenario, seed, duration_s, ideal=ideal, overrides=overrides)
        return self.results[key]

    def path(self, scenario="tokyo-bay-clean", seed=1, duration_s=None, ideal=False, overrides=None) -> pathlib.Path:
        import sim

        key = _key(scenario, seed, duration_s, ideal, overrides)
        if key not in self.files:
            result = self.result(scenario, seed, duration_s, ideal, overrides)
            name = f"{pathlib.Path(str(scenario)).stem}-s{seed}-d{duration_s or 'full'}-{len(self.files)}.mcap"
            path = self.root / name
            sim.write_trial(result, path)
            self.files[key] = path
        return self.files[key]


@pytest.fixture(scope="session")
def _sim_cache(tmp_path_factory) -> _SimCache:
    return _SimCache(tmp_path_factory.mktemp("sim_trials"))


@pytest.fixture(scope="session")
def sim_trial(_sim_cache):
    """Factory: ``sim_trial(scenario="tokyo-bay-clean", seed=1, duration_s=None, ideal=False, overrides=None)`` -> MCAP path."""
    return _sim_cache.path


@pytest.fixture(scope="session")
def sim_result(_sim_cache):
    """Factory: the same arguments as ``sim_trial`` -> ``sim.SimResult`` (arrays, no file)."""
    return _sim_cache.result


@pytest.fixture(scope="session")
def short_trial(sim_trial) -> pathlib.Path:
    """tokyo-bay-clean, seed 1, the GNSS leg plus 15 minutes of outage (1500 s), as an MCAP path."""
    return sim_trial("tokyo-bay-clean", seed=1, duration_s=SHORT_TRIAL_S)
