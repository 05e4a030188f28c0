"""The parameter table's ranges hold without ROS too: ``config_from_params`` (in-process
runs, the runner's YAML) and ``config_with`` (a live change) refuse a value outside a
parameter's range as the node's descriptor would, naming it, and change nothing."""

import dataclasses
import math

import pytest

from maslam_robot.params import (
    BEFORE_FIRST_TURN,
    INT_MAX,
    READ_ONLY,
    ROBOT_PARAMETERS,
    config_from_params,
    config_with,
)

RANGED = {
    name: spec
    for name, spec in ROBOT_PARAMETERS.items()
    if spec.low is not None and spec.high is not None and not isinstance(spec.default, bool)
}


def _outside(spec) -> list:
    """Values just outside the range, each side that has one."""

    def step(bound):
        return 1 if isinstance(spec.default, int) else 1e-6 * max(1.0, abs(bound))

    out = [spec.low - step(spec.low)]
    if spec.high < INT_MAX and math.isfinite(spec.high):
        out.append(spec.high + step(spec.high))
    return out


def test_the_ranged_parameters_are_many_and_their_defaults_inside():
    assert len(RANGED) >= 20  # the table's numbers, not a handful
    for name, spec in RANGED.items():
        assert spec.low <= spec.default <= spec.high, name
    config_from_params({})  # every default passes


@pytest.mark.parametrize("name", sorted(RANGED))
def test_a_value_outside_its_range_is_refused_by_name(name):
    spec = RANGED[name]
    for value in _outside(spec):
        with pytest.raises(ValueError, match=rf"^{name} must be in \[") as info:
            config_from_params({name: value})
        assert repr(value) in str(info.value)
    # its bounds themselves are inside (inclusive), where a config can take them
    for value in (spec.low, spec.high):
        if math.isfinite(value) and value < INT_MAX:
            try:
                config_from_params({name: type(spec.default)(value)})
            except ValueError as exc:  # a stricter rule of RobotConfig's own, not the range
                assert "must be in [" not in str(exc), (name, value, exc)


def test_a_live_change_outside_its_range_is_refused_and_changes_nothing():
    config = config_from_params({"robot_id": 2})
    live = [n for n in sorted(RANGED) if ROBOT_PARAMETERS[n].change != READ_ONLY]
    assert {"relay_interval", "resend_interval", "sighting_interval"} <= set(live)
    for name in live:
        before = dataclasses.replace(config)
        # (one fixed from the first turn is changed before it: relay_hops)
        taken = ROBOT_PARAMETERS[name].change != BEFORE_FIRST_TURN
        for value in _outside(RANGED[name]):
            with pytest.raises(ValueError, match=rf"^{name} must be in \["):
                config_with(config, {name: value}, turn_taken=taken)
        assert config == before, name
    # inside: taken
    assert config_with(config, {"resend_interval": 0}, turn_taken=True).resend_interval == 0
    with pytest.raises(ValueError, match="must be a number"):
        config_with(config, {"resend_interval": "often"}, turn_taken=True)
