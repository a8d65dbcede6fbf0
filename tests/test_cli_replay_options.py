"""The replay options are defined once (seatrial.replay_options) and every replaying command has them all."""

from __future__ import annotations

import argparse

import pytest

from seatrial.commands import demo, replay, report, view
from seatrial.replay_options import add_replay_options, method_configs

METHOD_OPTIONS = {"--no-slip", "--drift", "--m1", "--heading-aid", "--smooth", "--roll-pitch", "--method2-config"}


def _options(module) -> set[str]:
    p = argparse.ArgumentParser()
    module.add_arguments(p)
    return {o for a in p._actions for o in a.option_strings}


@pytest.mark.parametrize("module", [replay, view, report, demo])
def test_every_replaying_command_takes_every_method_option(module):
    opts = _options(module)
    assert METHOD_OPTIONS <= opts
    if module is not demo:  # the demo runs both methods on the outage its simulation marks
        assert {"--method", "--outage-start"} <= opts


def test_the_options_become_the_methods_configs():
    p = argparse.ArgumentParser()
    add_replay_options(p, default_method="both")
    args = p.parse_args(["--no-slip", "--m1", "dzupt_average=window", "--m1", "gate_window_s=30",
                         "--smooth", "--roll-pitch", "complementary"])
    assert method_configs(args, ["method1", "method2"]) == {
        "method1": {"dzupt_average": "window", "gate_window_s": 30, "slip": False},
        "method2": {"smooth": True, "roll_pitch": "complementary"}}
    with pytest.raises(ValueError, match="--smooth is a Method 2 option"):
        method_configs(args, ["method1"])
    assert method_configs(None, ["method1"]) == {"method1": {}}
