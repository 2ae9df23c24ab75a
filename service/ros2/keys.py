"""How rmw_zenoh names ROS 2 entities on Zenoh: data keys, liveliness tokens, the sample attachment.

Ground truth: ros2/rmw_zenoh `docs/design.md` ("Topic and Service name mapping to Zenoh key expressions",
"Graph Cache", "Publishers") and `rmw_zenoh_cpp/src/detail/liveliness_utils.cpp` (`TopicInfo`, `Entity`,
`qos_to_keyexpr`, `mangle_name`), `qos.cpp` (the defaults left out of a token's QoS) and
`attachment_helpers.cpp` (`AttachmentData::serialize_to_zbytes`).

- data key: `<domain_id>/<topic without its leading and trailing '/'>/<DDS type name>/<type hash>`,
  e.g. `0/robot1/lidar/points/sensor_msgs::msg::dds_::PointCloud2_/RIHS01_9198...`
- liveliness token of a node: `@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node>`; of a
  publisher (MP) or subscription (MS): `@ros2_lv/<domain>/<zid>/<nid>/<eid>/<kind>/<enclave>/<namespace>/<node>/
  <topic>/<type>/<hash>/<qos>`, every name mangled ('/' -> '%')
- attachment: sequence number (int64 LE), source timestamp (ns since the epoch, int64 LE), then the 16-byte
  source GID as a Zenoh-serialized sequence (a one-byte length, 16, then the bytes): 33 bytes
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Literal

import xxhash

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
POINTCLOUD2_DDS = "sensor_msgs::msg::dds_::PointCloud2_"
# REP-2011 type hash of sensor_msgs/msg/PointCloud2 (the same in Humble, Jazzy and Kilted: the message has not
# changed). Computed by rosbags' `Typestore.hash_rihs01` (tests/service/test_ros2_keys.py checks it), and the value
# ZettaScaleLabs/zenoh-ros-examples `rmw_zenoh/zenoh_sub.cxx` declares in its PointCloud2 liveliness token.
POINTCLOUD2_HASH = "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5"

ADMIN_SPACE = "@ros2_lv"
EntityKind = Literal["NN", "MP", "MS"]  # node, message publisher, message subscription
GID_BYTES = 16  # RMW_GID_STORAGE_SIZE
_ATTACHMENT = struct.Struct(f"<qqB{GID_BYTES}s")  # seq, stamp_ns, GID length (a 1-byte LEB128: 16), GID

# rmw's enums (rmw/types.h) and the defaults rmw_zenoh leaves out of a token (qos.cpp): reliable, volatile,
# keep last 42, infinite deadline/lifespan/lease, automatic liveliness.
RELIABILITY = {"reliable": 1, "best_effort": 2}
_DEFAULT_RELIABILITY, _DEFAULT_DEPTH = 1, 42


def dds_type_name(ros_type: str) -> str:
    """`pkg/msg/Name` -> `pkg::msg::dds_::Name_`, the type name as rmw_zenoh puts it in keys."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def mangle(name: str) -> str:
    """A ROS name inside one key chunk, as rmw_zenoh's `mangle_name`: every '/' becomes '%'."""
    return name.replace("/", "%")


def topic_key(domain_id: int, topic: str, dds_type: str = POINTCLOUD2_DDS, type_hash: str = POINTCLOUD2_HASH) -> str:
    """The data key expression of a topic (`topic` may hold `*` chunks: a subscription pattern)."""
    return f"{domain_id}/{topic.strip('/')}/{dds_type}/{type_hash}"


def topic_of_key(key: str) -> str:
    """The ROS topic of a data key (`0/robot1/lidar/points/<type>/<hash>` -> `/robot1/lidar/points`)."""
    chunks = key.split("/")
    if len(chunks) < 4:
        raise ValueError(f"not an rmw_zenoh data key (<domain>/<topic>/<type>/<hash>): {key!r}")
    return "/" + "/".join(chunks[1:-2])


def qos_keyexpr(reliability: str, depth: int) -> str:
    """The QoS chunk of a token (`qos_to_keyexpr`) for keep-last `depth`, volatile, no deadline/lifespan:
    a field equal to rmw_zenoh's default is left empty, so best effort depth 5 is `2::,5:,:,:,,`."""
    rel = RELIABILITY[reliability]
    rel_s = "" if rel == _DEFAULT_RELIABILITY else str(rel)
    depth_s = "" if depth == _DEFAULT_DEPTH else str(depth)
    return f"{rel_s}::,{depth_s}:,:,:,,"


@dataclass(frozen=True)
class NodeName:
    """Where the service sits in the ROS graph: one node, with its Zenoh session id and node id."""

    domain_id: int
    zid: str  # the session's Zenoh id as text (str(session.zid()))
    nid: int
    name: str
    namespace: str = "/"
    enclave: str = "/"

    def _prefix(self, eid: int, kind: EntityKind) -> str:
        return (
            f"{ADMIN_SPACE}/{self.domain_id}/{self.zid}/{self.nid}/{eid}/{kind}/"
            f"{mangle(self.enclave)}/{mangle(self.namespace)}/{mangle(self.name)}"
        )

    def node_token(self) -> str:
        return self._prefix(self.nid, "NN")

    def entity_token(
        self,
        eid: int,
        kind: EntityKind,
        topic: str,
        qos: str,
        dds_type: str = POINTCLOUD2_DDS,
        type_hash: str = POINTCLOUD2_HASH,
    ) -> str:
        """The liveliness token of a publisher (MP) or subscription (MS) of this node on `topic`."""
        return f"{self._prefix(eid, kind)}/{mangle(topic)}/{mangle(dds_type)}/{mangle(type_hash)}/{qos}"


def gid_of(token: str) -> bytes:
    """An entity's 16-byte GID as rmw_zenoh derives it (`Entity::Entity`): XXH3-128 of its liveliness token,
    the low 64 bits then the high 64 bits, each in little-endian order. So the GID in our samples' attachment
    is the one `ros2 topic info -v` computes from our token."""
    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(GID_BYTES, "little")


@dataclass(frozen=True)
class Attachment:
    """The attachment rmw_zenoh puts on every published sample."""

    sequence_number: int
    source_timestamp_ns: int
    source_gid: bytes

    def encode(self) -> bytes:
        if len(self.source_gid) != GID_BYTES:
            raise ValueError(f"source_gid must be {GID_BYTES} bytes, got {len(self.source_gid)}")
        return _ATTACHMENT.pack(self.sequence_number, self.source_timestamp_ns, GID_BYTES, self.source_gid)

    @classmethod
    def decode(cls, raw: bytes) -> Attachment:
        """Raises ValueError naming what was expected when `raw` is not rmw_zenoh's 33-byte attachment."""
        if len(raw) != _ATTACHMENT.size:
            raise ValueError(f"an rmw_zenoh attachment is {_ATTACHMENT.size} bytes, got {len(raw)}")
        seq, stamp_ns, gid_len, gid = _ATTACHMENT.unpack(raw)
        if gid_len != GID_BYTES:
            raise ValueError(f"the attachment's GID must be {GID_BYTES} bytes, its length byte says {gid_len}")
        return cls(seq, stamp_ns, gid)
