"""The rmw_zenoh mapping (service/ros2/keys.py) against the values rmw_zenoh itself documents and uses.

Sources, quoted in the tests below:
- ros2/rmw_zenoh docs/design.md, "Topic and Service name mapping to Zenoh key expressions" (the `chatter`
  examples), "Graph Cache" (the liveliness token examples) and "Publishers" (the attachment layout)
- ros2/rmw_zenoh rmw_zenoh_cpp/src/detail/liveliness_utils.cpp (`qos_to_keyexpr`) and qos.cpp (its defaults)
- ZettaScaleLabs/zenoh-ros-examples rmw_zenoh/zenoh_sub.cxx: the PointCloud2 subscription token
  `.../sensor_msgs::msg::dds_::PointCloud2_/RIHS01_9198cabf...e2b5/::,5:,:,:,,`
"""

from __future__ import annotations

import struct

import pytest
import xxhash
import zenoh
from rosbags.typesys import Stores, get_typestore

from service.ros2 import keys

# docs/design.md: the type hash of std_msgs/msg/String in its `chatter` examples
DESIGN_STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
# ZettaScaleLabs/zenoh-ros-examples rmw_zenoh/zenoh_sub.cxx: PointCloud2 as rmw_zenoh on Jazzy hashes it
EXAMPLES_POINTCLOUD2_HASH = "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5"


def test_pointcloud2_type_hash_is_the_one_rmw_zenoh_uses() -> None:
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    assert jazzy.hash_rihs01("std_msgs/msg/String") == DESIGN_STRING_HASH  # rosbags hashes as rosidl does
    assert jazzy.hash_rihs01(keys.POINTCLOUD2) == keys.POINTCLOUD2_HASH == EXAMPLES_POINTCLOUD2_HASH
    assert keys.dds_type_name(keys.POINTCLOUD2) == keys.POINTCLOUD2_DDS == "sensor_msgs::msg::dds_::PointCloud2_"


def test_data_keys_match_design_md() -> None:
    string = keys.dds_type_name("std_msgs/msg/String")
    assert keys.topic_key(0, "/chatter", string, DESIGN_STRING_HASH) == (
        "0/chatter/std_msgs::msg::dds_::String_/" + DESIGN_STRING_HASH
    )
    assert keys.topic_key(0, "/robot1/chatter", string, DESIGN_STRING_HASH) == (
        "0/robot1/chatter/std_msgs::msg::dds_::String_/" + DESIGN_STRING_HASH
    )
    lidar = keys.topic_key(0, "/robot1/lidar/points")
    assert lidar == f"0/robot1/lidar/points/sensor_msgs::msg::dds_::PointCloud2_/{EXAMPLES_POINTCLOUD2_HASH}"
    assert keys.topic_of_key(lidar) == "/robot1/lidar/points"
    pattern = keys.topic_key(7, "/*/lidar/points")
    assert zenoh.KeyExpr(pattern).intersects(zenoh.KeyExpr(keys.topic_key(7, "/r2/lidar/points")))
    assert not zenoh.KeyExpr(pattern).intersects(zenoh.KeyExpr(lidar))  # another domain
    with pytest.raises(ValueError, match="rmw_zenoh data key"):
        keys.topic_of_key("0/chatter")


def test_liveliness_tokens_match_design_md() -> None:
    string = keys.dds_type_name("std_msgs/msg/String")
    listener = keys.NodeName(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "listener")
    assert listener.node_token() == "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    sub = listener.entity_token(10, "MS", "/chatter", keys.qos_keyexpr("reliable", 10), string, DESIGN_STRING_HASH)
    assert sub == (
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/"
        f"{DESIGN_STRING_HASH}/::,10:,:,:,,"
    )
    talker = keys.NodeName(2, "8b20917502ee955ac4476e0266340d5c", 0, "talker")
    pub = talker.entity_token(10, "MP", "/chatter", keys.qos_keyexpr("reliable", 7), string, DESIGN_STRING_HASH)
    assert pub.endswith(f"/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/{DESIGN_STRING_HASH}/::,7:,:,:,,")
    # zenoh_sub.cxx's PointCloud2 subscription (keep last 5, reliable) and ours, best effort (sensor data)
    node = keys.NodeName(0, "abc", 0, "zenoh_sub")
    assert node.entity_token(3, "MS", "/point_cloud", keys.qos_keyexpr("reliable", 5)) == (
        f"@ros2_lv/0/abc/0/3/MS/%/%/zenoh_sub/%point_cloud/sensor_msgs::msg::dds_::PointCloud2_/"
        f"{EXAMPLES_POINTCLOUD2_HASH}/::,5:,:,:,,"
    )
    assert keys.qos_keyexpr("best_effort", 5) == "2::,5:,:,:,,"  # BEST_EFFORT = 2 (rmw/types.h)
    assert keys.qos_keyexpr("reliable", 42) == "::,:,:,:,,"  # every field rmw_zenoh's default: all left out
    assert keys.mangle("/robot1/terrain/predicted") == "%robot1%terrain%predicted"


def test_attachment_layout_is_design_md_and_zenoh_ext_serialization() -> None:
    gid = bytes(range(16))
    att = keys.Attachment(41, 1_700_000_000_123_456_789, gid)
    raw = att.encode()
    # design.md: 8 bytes int64 LE sequence number, 8 bytes int64 LE ns timestamp, 1 length byte (16), 16 GID bytes
    assert raw == struct.pack("<q", 41) + struct.pack("<q", 1_700_000_000_123_456_789) + b"\x10" + gid
    # rmw_zenoh writes it with zenoh-cpp's ext::Serializer; zenoh-python's is the same format
    ext = zenoh.ext.z_serialize((zenoh.ext.Int64(41), zenoh.ext.Int64(1_700_000_000_123_456_789), gid))
    assert ext.to_bytes() == raw
    assert keys.Attachment.decode(raw) == att
    with pytest.raises(ValueError, match="33 bytes"):
        keys.Attachment.decode(raw[:-1])
    with pytest.raises(ValueError, match="length byte says 15"):
        keys.Attachment.decode(raw[:16] + b"\x0f" + gid)
    with pytest.raises(ValueError, match="16 bytes"):
        keys.Attachment(1, 1, b"short").encode()


def test_gids_are_xxh3_128_of_the_token_low_half_first() -> None:
    # liveliness_utils.cpp: memcpy(gid, &hash.low64, 8); memcpy(gid + 8, &hash.high64, 8) on a little-endian host
    assert xxhash.xxh3_128_hexdigest(b"abc") == "06b05ab6733a618578af5f94892f3950"  # the XXH3-128 test vector
    node = keys.NodeName(0, "abc", 0, "terrain_extension")
    a = node.entity_token(1, "MP", "/r1/terrain/predicted", "2::,5:,:,:,,")
    b = node.entity_token(2, "MP", "/r1/terrain/extended", "2::,5:,:,:,,")
    h = xxhash.xxh3_128_intdigest(a.encode())
    assert keys.gid_of(a) == struct.pack("<QQ", h & (2**64 - 1), h >> 64)
    assert keys.gid_of(a) != keys.gid_of(b) and len(keys.gid_of(a)) == keys.GID_BYTES
