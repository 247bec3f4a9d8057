"""era_sim.markers: the arm as RViz markers, geometry without ROS."""
from __future__ import annotations

import math

import numpy as np
import pytest

from era_sim.markers import FRAME, arm_markers
from era_sim.params import load_params
from era_sim.render import ENGAGED_RGB, LOCKED_RGB


def _by(specs):
    return {(m.ns, m.id): m for m in specs}


@pytest.mark.parametrize("angle", [-0.7, 0.0, 0.3, 1.1])
def test_the_tip_is_at_the_angle_in_the_x_z_plane(angle):
    p = load_params(4)
    by = _by(arm_markers(p, 0b0101, [0.0] * 4, angle, 0.2))
    tip = by[("arm", 0)].points[1]
    assert tip == pytest.approx((p.length * math.cos(angle), 0.0, p.length * math.sin(angle)))
    assert by[("arm", 1)].position == pytest.approx(tip)
    g = by[("goal", 0)].position
    assert math.atan2(g[2], g[0]) == pytest.approx(0.2)
    assert FRAME == "era_base"


def test_springs_are_coloured_by_their_clutch_and_sized_by_displacement():
    p = load_params(4)
    x = [0.0, 0.5 * p.x_max, p.x_min, 0.25 * p.x_max]
    by = _by(arm_markers(p, 0b0101, x, 0.0, 0.0))
    rgb = [tuple(round(c * 255) for c in by[("springs", i)].rgba[:3]) for i in range(4)]
    assert rgb == [ENGAGED_RGB, LOCKED_RGB, ENGAGED_RGB, LOCKED_RGB]
    h = [by[("springs", i)].scale[2] for i in range(4)]
    assert h[1] > h[3] > h[0] > 0          # taller with |x|; a bar at rest is a sliver
    assert by[("springs", 2)].position[2] < 0 < by[("springs", 1)].position[2]  # sign of x


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e308])
def test_a_state_past_its_range_is_drawn_at_the_limit_not_at_infinity(bad):
    p = load_params(3)
    specs = arm_markers(p, 0b111, [bad, 0.0, -bad], bad, 0.0)
    for m in specs:
        assert np.all(np.isfinite(m.position)) and np.all(np.isfinite(m.scale))
        assert all(np.all(np.isfinite(pt)) for pt in m.points)


def test_a_reference_replaces_the_goal_in_the_drawing_and_the_label():
    p = load_params(3)
    by = _by(arm_markers(p, 0, [0.0] * 3, 0.0, goal=0.5, reference=-0.25, episode=2, step=7))
    g = by[("goal", 0)].position
    assert math.atan2(g[2], g[0]) == pytest.approx(-0.25)
    assert by[("label", 0)].text.startswith("episode 2 step 7") and "reference -14.3" in by[("label", 0)].text


def test_a_recorder_knows_the_markers_type_and_the_bag_typestore_can_read_it():
    """record_node records ``markers`` by name (add it to ``topics``) and the
    bag reader's typestore deserializes it, so Foxglove and era video replay it."""
    pytest.importorskip("rclpy", reason="record_node imports rclpy")
    from era_sim.bag import typestore
    from era_sim.record_node import DEFAULT_TOPICS, KNOWN_TYPES

    assert KNOWN_TYPES["markers"] == "visualization_msgs/msg/MarkerArray"
    assert "markers" not in DEFAULT_TOPICS      # a bag stays small unless asked
    store = typestore()
    Marker = store.types["visualization_msgs/msg/Marker"]
    assert Marker.TEXT_VIEW_FACING == 9 and "visualization_msgs/msg/MarkerArray" in store.types
    # a round trip through CDR, as a bag holds it
    from era_sim.markers import arm_markers
    from era_sim.params import load_params
    H, Tm = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    P, Q, V, C = (store.types[f"geometry_msgs/msg/{t}"] for t in ("Point", "Quaternion", "Vector3", "Pose"))
    Col, Dur = store.types["std_msgs/msg/ColorRGBA"], store.types["builtin_interfaces/msg/Duration"]
    MeshFile = store.types["visualization_msgs/msg/MeshFile"]
    ms = []
    for m in arm_markers(load_params(3), 0b101, [0.0] * 3, 0.3, 0.1):
        ms.append(Marker(header=H(stamp=Tm(sec=1, nanosec=2), frame_id="era_base"), ns=m.ns, id=m.id, type=m.type,
                         action=0, pose=C(position=P(x=m.position[0], y=m.position[1], z=m.position[2]),
                                          orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0)),
                         scale=V(x=m.scale[0], y=m.scale[1], z=m.scale[2]),
                         color=Col(r=m.rgba[0], g=m.rgba[1], b=m.rgba[2], a=m.rgba[3]), lifetime=Dur(sec=0, nanosec=0),
                         frame_locked=True, points=[P(x=p[0], y=p[1], z=p[2]) for p in m.points], colors=[],
                         texture_resource="", texture=store.types["sensor_msgs/msg/CompressedImage"](
                             header=H(stamp=Tm(sec=0, nanosec=0), frame_id=""), format="", data=np.zeros(0, np.uint8)),
                         uv_coordinates=[], text=m.text, mesh_resource="",
                         mesh_file=MeshFile(filename="", data=np.zeros(0, np.uint8)),
                         mesh_use_embedded_materials=False))
    arr = store.types["visualization_msgs/msg/MarkerArray"](markers=ms)
    back = store.deserialize_cdr(store.serialize_cdr(arr, "visualization_msgs/msg/MarkerArray"),
                                 "visualization_msgs/msg/MarkerArray")
    assert [(m.ns, m.id) for m in back.markers] == [(m.ns, m.id) for m in ms]
    assert back.markers[-1].text == ms[-1].text and back.markers[0].points[1].z == ms[0].points[1].z
