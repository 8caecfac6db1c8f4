#!/usr/bin/env python3
"""Receive a pinhole camera's ROS 2 images without ROS: a plain Zenoh client and rosbags.

    pip install eclipse-zenoh rosbags numpy
    python3 examples/python/ros2_listen.py front --connect tcp/127.0.0.1:7447

The daemon runs with `[ros2] enabled = true` (see config/ros2.toml); `--connect` is the Zenoh
router (rmw_zenohd) or the daemon's `listen` endpoint in peer mode. A ROS 2 node with
RMW_IMPLEMENTATION=rmw_zenoh_cpp subscribes to the same topic, /<camera>/image_raw.
"""

import argparse
import json
import time

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore

ap = argparse.ArgumentParser()
ap.add_argument("camera")
ap.add_argument("--connect", default="tcp/127.0.0.1:7447")
ap.add_argument("--domain", type=int, default=0)
ap.add_argument("--namespace", default="", help="the daemon's [ros2] namespace, e.g. /lab")
ap.add_argument("--count", type=int, default=10)
args = ap.parse_args()

types = get_typestore(Stores.ROS2_JAZZY)
topic = f"{args.namespace.strip('/')}/{args.camera}/image_raw".lstrip("/")
# rmw_zenoh's key: <domain>/<topic>/<DDS type name>/<type hash>.
key = f"{args.domain}/{topic}/sensor_msgs::msg::dds_::Image_/{types.hash_rihs01('sensor_msgs/msg/Image')}"

conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
with zenoh.open(conf) as session:
    sub = session.declare_subscriber(key)
    for n, sample in zip(range(args.count), sub):
        msg = types.deserialize_cdr(sample.payload.to_bytes(), "sensor_msgs/msg/Image")
        rgb = np.asarray(msg.data).reshape(msg.height, msg.width, 3)
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        print(
            f"{msg.header.frame_id} {msg.width}x{msg.height} {msg.encoding} "
            f"mean {rgb.mean():.1f}, {1e3 * (time.time() - stamp):.1f} ms after capture"
        )
