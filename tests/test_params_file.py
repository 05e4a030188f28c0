"""The ROS parameter files the launcher writes, read by rcl's own parser (a node made
with ``--ros-args --params-file``), not by PyYAML: every string stays a string.

The bug this guards against: a run id is random hex, and one such as ``671195538218e5``
(digits and one ``e``) was written bare by ``yaml.safe_dump`` (YAML 1.1 reads it as a
string, so PyYAML does not quote it) and read by rcl as the double 6.71195538218e+16;
the testbed then refused its string parameter ``run_id`` and the run did not start
(about one run in a thousand).
"""

import pytest
import rclpy
import yaml
from rclpy.exceptions import InvalidParameterTypeException

from maslam_testbed.ros.launcher import params_yaml

# strings that rcl's parser would type otherwise when bare
LOOKALIKES = ["671195538218e5", "1e5", "12", "0x1f", "true", "null", "3.5", "-7", ".inf", ""]


def declared(path, name, values, tmp_domain):
    """The values rcl's parser hands a node declaring ``values`` (with their defaults'
    types) from the parameter file at ``path``."""
    context = rclpy.Context()
    rclpy.init(
        context=context, domain_id=tmp_domain, args=["--ros-args", "--params-file", str(path)]
    )
    try:
        node = rclpy.create_node(name, context=context)
        try:
            return {k: node.declare_parameter(k, v).value for k, v in values.items()}
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_string_values_that_look_like_numbers_stay_strings(tmp_path, ros_domain):
    params = {f"s{i}": v for i, v in enumerate(LOOKALIKES)}
    params.update(number=3, ratio=0.5, flag=True, ids=[1, 2], names=["1e5", "a"])
    path = tmp_path / "p.yaml"
    path.write_text(params_yaml({"/probe": {"ros__parameters": params}}))
    assert yaml.safe_load(path.read_text())["/probe"]["ros__parameters"] == params
    defaults = {k: (type(v)() if not isinstance(v, list) else v) for k, v in params.items()}
    assert declared(path, "probe", defaults, ros_domain) == params


def test_the_bare_dump_is_what_failed(tmp_path, ros_domain):
    """The reference: the same value written by ``yaml.safe_dump`` is refused by rcl (if
    this ever passes, rcl or PyYAML changed and the quoting is only a safeguard)."""
    path = tmp_path / "bare.yaml"
    path.write_text(yaml.safe_dump({"/probe": {"ros__parameters": {"run_id": "671195538218e5"}}}))
    with pytest.raises(InvalidParameterTypeException):
        declared(path, "probe", {"run_id": ""}, ros_domain)
