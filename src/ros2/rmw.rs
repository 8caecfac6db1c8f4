//! rmw_zenoh's conventions, as data: the key a topic's samples are put on, the liveliness
//! tokens that make nodes and publishers visible to `ros2 node list` / `ros2 topic list`, the
//! compact QoS string in those tokens, the entity GID and the attachment every sample carries.
//!
//! Written from rmw_zenoh's `docs/design.md` (Jazzy and later) and checked against its
//! examples in the tests below; `tools/ros2/test_ros2.py` checks the same strings from the
//! other side with PyPI `rosbags`' type hashes. Nothing here touches the network.

/// One message type: its DDS name (what rmw_zenoh puts in keys) and its REP-2016 type hash.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MessageType {
    /// `sensor_msgs/msg/Image`, as ROS tools print it.
    pub ros_name: &'static str,
    /// `sensor_msgs::msg::dds_::Image_`, as rmw_zenoh writes it in keys.
    pub dds_name: &'static str,
    /// `RIHS01_` and the SHA-256 of the type description (rosidl's, for Jazzy's sensor_msgs).
    pub hash: &'static str,
}

pub const IMAGE: MessageType = MessageType {
    ros_name: "sensor_msgs/msg/Image",
    dds_name: "sensor_msgs::msg::dds_::Image_",
    hash: "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
};

pub const CAMERA_INFO: MessageType = MessageType {
    ros_name: "sensor_msgs/msg/CameraInfo",
    dds_name: "sensor_msgs::msg::dds_::CameraInfo_",
    hash: "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275",
};

pub const COMPRESSED_IMAGE: MessageType = MessageType {
    ros_name: "sensor_msgs/msg/CompressedImage",
    dds_name: "sensor_msgs::msg::dds_::CompressedImage_",
    hash: "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a",
};

/// The QoS a publisher announces. Only what pinhole sets; deadline, lifespan and liveliness
/// stay at rmw_zenoh's defaults (infinite, automatic), which its compact form leaves empty.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Qos {
    pub reliability: Reliability,
    /// KEEP_LAST depth.
    pub depth: u32,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reliability {
    /// Frames are dropped rather than queued when the network or a reader is slow (the ROS
    /// `SensorDataQoS` choice for cameras).
    BestEffort,
    /// Frames wait for a slow network; the bridge skips shared frames meanwhile.
    Reliable,
}

/// rmw_zenoh's defaults, which its compact QoS form writes as empty fields.
const DEFAULT_DEPTH: u32 = 42;

impl Qos {
    /// rmw_zenoh's `qos_to_keyexpr`: `<reliability>:<durability>:<history>,<depth>:` then
    /// deadline, lifespan and liveliness, each field empty when it is rmw_zenoh's default
    /// (reliable, volatile, keep-last, depth 42, infinite, automatic). Enum values are rmw's
    /// (`rmw/types.h`): best effort is 2.
    pub fn keyexpr(&self) -> String {
        let reliability = match self.reliability {
            Reliability::Reliable => "",
            Reliability::BestEffort => "2",
        };
        let depth = if self.depth == DEFAULT_DEPTH {
            String::new()
        } else {
            self.depth.to_string()
        };
        format!("{reliability}::,{depth}:,:,:,,")
    }
}

/// `/` to `%`, as rmw_zenoh mangles names inside a liveliness token (a token's parts are
/// separated by `/`).
pub fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// A ROS name checked: non-empty parts of letters, digits and `_`, not starting with a digit
/// (ROS 2's rules for topic and node names, which also keeps every key expression valid).
pub fn check_name_part(part: &str) -> bool {
    !part.is_empty()
        && !part.as_bytes()[0].is_ascii_digit()
        && part.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_')
}

/// A namespace in its fully-qualified form (`/` or `/a/b`), or None when it is not one.
pub fn normalize_namespace(ns: &str) -> Option<String> {
    let trimmed = ns.trim_matches('/');
    if trimmed.is_empty() {
        return Some("/".into());
    }
    if trimmed.split('/').all(check_name_part) {
        Some(format!("/{trimmed}"))
    } else {
        None
    }
}

/// The fully-qualified topic `<namespace>/<name>` (`namespace` normalised, `name` relative).
pub fn topic(namespace: &str, name: &str) -> String {
    if namespace == "/" {
        format!("/{name}")
    } else {
        format!("{namespace}/{name}")
    }
}

/// Where samples of `topic` (fully qualified) are put: `<domain>/<topic without the leading
/// slash>/<dds type>/<hash>`.
pub fn data_key(domain: u32, topic: &str, ty: &MessageType) -> String {
    format!(
        "{domain}/{}/{}/{}",
        topic.trim_start_matches('/'),
        ty.dds_name,
        ty.hash
    )
}

/// The node a session's entities belong to.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NodeId {
    pub domain: u32,
    /// The Zenoh session id, as Zenoh prints it.
    pub zid: String,
    /// The node's number within the session.
    pub node: u32,
    /// Normalised (`/` or `/a/b`).
    pub namespace: String,
    pub name: String,
}

impl NodeId {
    fn prefix(&self, entity: u32, kind: &str) -> String {
        // No SROS enclave: the root enclave `/`, mangled.
        format!(
            "@ros2_lv/{}/{}/{}/{entity}/{kind}/%/{}/{}",
            self.domain,
            self.zid,
            self.node,
            mangle(&self.namespace),
            self.name
        )
    }

    /// The node's own token (`NN`; its entity id is its node id).
    pub fn node_token(&self) -> String {
        self.prefix(self.node, "NN")
    }

    /// A message publisher's token (`MP`) for entity `entity` of this node.
    pub fn publisher_token(&self, entity: u32, topic: &str, ty: &MessageType, qos: &Qos) -> String {
        format!(
            "{}/{}/{}/{}/{}",
            self.prefix(entity, "MP"),
            mangle(topic),
            ty.dds_name,
            ty.hash,
            qos.keyexpr()
        )
    }
}

/// The entity's GID as rmw_zenoh makes it: the XXH3 128-bit hash of its liveliness token,
/// low 64 bits first, each half in little-endian order (rmw_zenoh copies the two halves in
/// memory order on the little-endian machines it runs on).
#[cfg(feature = "ros2")]
pub fn gid(token: &str) -> [u8; 16] {
    let h = xxhash_rust::xxh3::xxh3_128(token.as_bytes());
    let mut g = [0u8; 16];
    g[..8].copy_from_slice(&(h as u64).to_le_bytes());
    g[8..].copy_from_slice(&((h >> 64) as u64).to_le_bytes());
    g
}

/// Length of the attachment every rmw_zenoh sample carries.
pub const ATTACHMENT_LEN: usize = 33;

/// The attachment: the publisher's sequence number (from 1) and the source timestamp (ns
/// since the epoch), both i64 little-endian, then the GID's length (16) and the GID.
pub fn attachment(sequence: i64, source_timestamp_ns: i64, gid: &[u8; 16]) -> [u8; ATTACHMENT_LEN] {
    let mut a = [0u8; ATTACHMENT_LEN];
    a[..8].copy_from_slice(&sequence.to_le_bytes());
    a[8..16].copy_from_slice(&source_timestamp_ns.to_le_bytes());
    a[16] = 16;
    a[17..].copy_from_slice(gid);
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn design_md_examples() {
        // design.md: the talker's publisher on `chatter`, depth 7, otherwise default QoS.
        let string = MessageType {
            ros_name: "std_msgs/msg/String",
            dds_name: "std_msgs::msg::dds_::String_",
            hash: "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
        };
        let talker = NodeId {
            domain: 2,
            zid: "8b20917502ee955ac4476e0266340d5c".into(),
            node: 0,
            namespace: "/".into(),
            name: "talker".into(),
        };
        let qos = Qos {
            reliability: Reliability::Reliable,
            depth: 7,
        };
        assert_eq!(
            talker.publisher_token(10, "/chatter", &string, &qos),
            "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/\
             std_msgs::msg::dds_::String_/\
             RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,"
        );
        let listener = NodeId {
            zid: "aac3178e146ba6f1fc6e6a4085e77f21".into(),
            name: "listener".into(),
            ..talker
        };
        assert_eq!(
            listener.node_token(),
            "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
        );
        assert_eq!(
            data_key(0, "/robot1/chatter", &string),
            "0/robot1/chatter/std_msgs::msg::dds_::String_/\
             RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
        );
    }

    #[test]
    fn qos_fields_are_empty_at_the_default() {
        let q = Qos {
            reliability: Reliability::BestEffort,
            depth: 42,
        };
        assert_eq!(q.keyexpr(), "2::,:,:,:,,");
        let q = Qos {
            reliability: Reliability::BestEffort,
            depth: 5,
        };
        assert_eq!(q.keyexpr(), "2::,5:,:,:,,");
    }

    #[test]
    fn namespaces_and_topics() {
        assert_eq!(normalize_namespace("").as_deref(), Some("/"));
        assert_eq!(normalize_namespace("/").as_deref(), Some("/"));
        assert_eq!(normalize_namespace("robot1").as_deref(), Some("/robot1"));
        assert_eq!(normalize_namespace("/a/b/").as_deref(), Some("/a/b"));
        assert_eq!(normalize_namespace("/a//b"), None);
        assert_eq!(normalize_namespace("/1a"), None);
        assert_eq!(normalize_namespace("/a b"), None);
        assert_eq!(normalize_namespace("/a*"), None);
        assert_eq!(topic("/", "front/image_raw"), "/front/image_raw");
        assert_eq!(topic("/r1", "front/image_raw"), "/r1/front/image_raw");
        let node = NodeId {
            domain: 0,
            zid: "1".into(),
            node: 0,
            namespace: "/r1".into(),
            name: "pinhole".into(),
        };
        assert_eq!(node.node_token(), "@ros2_lv/0/1/0/0/NN/%/%r1/pinhole");
    }

    #[test]
    fn attachment_layout() {
        let gid: [u8; 16] = std::array::from_fn(|i| i as u8 + 1);
        let a = attachment(3, 1_700_000_000_123_456_789, &gid);
        assert_eq!(&a[..8], &3i64.to_le_bytes());
        assert_eq!(&a[8..16], &1_700_000_000_123_456_789i64.to_le_bytes());
        assert_eq!(a[16], 16);
        assert_eq!(&a[17..], &gid);
    }

    #[cfg(feature = "ros2")]
    #[test]
    fn gid_is_xxh3_128_of_the_token() {
        // XXH3-128 of the empty input is 0x99aa06d3014798d86001c324468d497f (xxHash's test
        // vectors); its low half comes first.
        let g = gid("");
        assert_eq!(&g[..8], &0x6001c324468d497fu64.to_le_bytes());
        assert_eq!(&g[8..], &0x99aa06d3014798d8u64.to_le_bytes());
    }
}
