"""ROS message type stores for ROS1 and ROS2 bags, with the types rosbags does not ship."""

from __future__ import annotations

from functools import cache

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

# rosbags' ROS1 store lacks tf2_msgs; its definition is the same in ROS1 and ROS2.
_TFMESSAGE_MSG = "geometry_msgs/TransformStamped[] transforms\n"
# velodyne_msgs (the ROS driver's raw packets) is in neither store; a ROS1 bag carries the
# definitions, a ROS2 sqlite3 bag does not. ROS1 spells the stamp `time`.
_VELODYNE_PACKET_MSG = {"ros1": "time stamp\nuint8[1206] data\n",
                        "ros2": "builtin_interfaces/Time stamp\nuint8[1206] data\n"}
_VELODYNE_SCAN_MSG = "std_msgs/Header header\nvelodyne_msgs/VelodynePacket[] packets\n"


@cache
def typestore(fmt: str) -> Typestore:
    """Type store for ``fmt`` ('ros1' or 'ros2'), with tf2_msgs/msg/TFMessage and
    velodyne_msgs (VelodynePacket, VelodyneScan) registered."""
    if fmt == "ros1":
        store = get_typestore(Stores.ROS1_NOETIC)
    elif fmt == "ros2":
        store = get_typestore(Stores.ROS2_HUMBLE)
    else:
        raise ValueError(f"unknown bag format {fmt!r}: expected 'ros1' or 'ros2'")
    if "tf2_msgs/msg/TFMessage" not in store.types:
        store.register(get_types_from_msg(_TFMESSAGE_MSG, "tf2_msgs/msg/TFMessage"))
    if "velodyne_msgs/msg/VelodyneScan" not in store.types:
        store.register(get_types_from_msg(_VELODYNE_PACKET_MSG[fmt],
                                          "velodyne_msgs/msg/VelodynePacket"))
        store.register(get_types_from_msg(_VELODYNE_SCAN_MSG, "velodyne_msgs/msg/VelodyneScan"))
    return store
