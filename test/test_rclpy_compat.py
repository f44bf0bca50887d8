"""The private rclpy API the node relies on still behaves as the node expects."""

from __future__ import annotations

from rclpy.parameter import Parameter

from sky_filter_ros.ros import rclpy_compat


def test_start_values_of_undeclared_parameters_are_readable(ros_executor):
    import rclpy

    node = rclpy.create_node("sky_filter_compat_probe",
                             parameter_overrides=[Parameter("fov.radius", value=640),
                                                  Parameter("sky_treshold", value=0.6)],
                             automatically_declare_parameters_from_overrides=False)
    try:
        given = rclpy_compat.parameter_overrides(node)
        assert {name: p.value for name, p in given.items()} == {"fov.radius": 640,
                                                                 "sky_treshold": 0.6}
        assert not node.has_parameter("fov.radius")  # given, yet undeclared: only here
    finally:
        node.destroy_node()


def test_an_rclpy_without_the_attribute_gives_no_values():
    class Bare:
        pass

    assert rclpy_compat.parameter_overrides(Bare()) == {}


def test_rcl_error_is_an_exception_type():
    assert issubclass(rclpy_compat.RCLError, Exception)
