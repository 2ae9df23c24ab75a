"""ROS 2 over Zenoh, as `rmw_zenoh` (ROS 2 Jazzy and later) puts ROS 2 topics on Zenoh: no bridge, no custom message.

- `keys`: the rmw_zenoh mapping: data key expressions, the type name and hash of `sensor_msgs/msg/PointCloud2`,
  liveliness tokens (graph discovery) and the attachment on every sample
- `codec`: `sensor_msgs/msg/PointCloud2` CDR <-> float32 point rows, via `rosbags`
- `bridge`: subscribes to robots' PointCloud2 topics, predicts through the shared pipeline, publishes the answers

Started beside the Zenoh transport when `TERRAIN_ROS_ENABLED=true` (service/runtime.py); see docs/ros2.md.
"""
