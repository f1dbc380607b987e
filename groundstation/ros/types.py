"""The type stores the bags are written with: ROS 1 Noetic and ROS 2 Humble, plus the message
types they lack (`tf2_msgs/TFMessage` in rosbags' Noetic store, `mavros_msgs/State`), whose
definitions then travel in the bag (its connections' `msgdef`)."""

from __future__ import annotations

from functools import cache
from typing import Any, Literal

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

Format = Literal["ros1", "ros2"]

_EXTRA = {
    "tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
    "mavros_msgs/msg/State": (
        "std_msgs/Header header\nbool connected\nbool armed\nbool guided\nbool manual_input\n"
        "string mode\nuint8 system_status\n"),
}


@cache
def typestore(fmt: Format) -> Any:
    """The rosbags `Typestore` for `fmt`, with our extra types registered."""
    store = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
    extra: dict[str, Any] = {}
    for name, text in _EXTRA.items():
        if name not in store.types:
            extra.update(get_types_from_msg(text, name))
    if extra:
        store.register(extra)
    return store
