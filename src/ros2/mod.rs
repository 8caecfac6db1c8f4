//! ROS 2 nodes and other hosts: each camera's frames as `sensor_msgs` over Zenoh, in
//! rmw_zenoh's format, so a pinhole camera is a ROS 2 topic (Jazzy and later, with
//! `RMW_IMPLEMENTATION=rmw_zenoh_cpp`) on this host and every host its Zenoh network reaches,
//! with no bridge process and no ROS installation on the vision box.
//!
//! Why Zenoh and not iceoryx2 across hosts: iceoryx2 is shared memory and ends at the box's
//! edge; rmw_zenoh already speaks Zenoh, and a plain Zenoh client (Python, C, Rust) can read
//! the same keys without ROS.
//!
//! The daemon opens one Zenoh session, declares one ROS node (`[ros2] node_name`), and per
//! camera runs a bridge thread (`bridge`, feature `ros2`) that reads the shared frames as an
//! ordinary subscriber, like the JPEG encoder, so a slow network never slows the ISP: the
//! bridge skips frames instead. `rmw` holds rmw_zenoh's key and token formats, `cdr` the
//! message encoding; both are pure and tested without a network.

pub mod cdr;
pub mod rmw;

#[cfg(feature = "ros2")]
pub mod bridge;

use serde::Deserialize;

use crate::error::{Error, Result};

/// `[ros2]`: daemon-wide, because one Zenoh session and one ROS node carry every camera.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Config {
    /// Publish the cameras to ROS 2 (needs a build with `--features ros2`).
    pub enabled: bool,
    /// `ROS_DOMAIN_ID` of the readers (0 to 232, ROS 2's range).
    pub domain_id: u32,
    /// Topics are `<namespace>/<camera>/image_raw` and so on; `/` (the default) for none.
    pub namespace: String,
    /// The node `ros2 node list` shows.
    pub node_name: String,
    /// Zenoh's mode: "client" (through a router: rmw_zenohd on the box, the ROS 2 default
    /// setup) or "peer" (readers connect to the daemon's `listen` endpoints directly).
    pub mode: String,
    /// Zenoh endpoints to connect to, e.g. `["tcp/127.0.0.1:7447"]` (rmw_zenohd).
    pub connect: Vec<String>,
    /// Zenoh endpoints to listen on, e.g. `["tcp/127.0.0.1:7448"]`.
    pub listen: Vec<String>,
    /// Allow `listen` endpoints other hosts can reach (frames go to whoever connects).
    pub allow_remote: bool,
    /// "best_effort" (a slow reader or network loses frames; ROS's sensor-data QoS) or
    /// "reliable" (frames wait; the bridge skips shared frames meanwhile).
    pub reliability: String,
    /// KEEP_LAST depth announced to readers.
    pub depth: u32,
}

impl Default for Ros2Config {
    fn default() -> Self {
        Self {
            enabled: false,
            domain_id: 0,
            namespace: "/".into(),
            node_name: "pinhole".into(),
            mode: "client".into(),
            connect: vec!["tcp/127.0.0.1:7447".into()],
            listen: Vec::new(),
            allow_remote: false,
            reliability: "best_effort".into(),
            depth: 5,
        }
    }
}

/// Zenoh's mode for the daemon's session.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Client,
    Peer,
}

impl Ros2Config {
    /// Checks what serde cannot, with errors naming the key.
    pub fn validate(&self) -> Result<()> {
        if !self.enabled {
            return Ok(());
        }
        if !cfg!(feature = "ros2") {
            return Err(Error::config(
                "ros2.enabled",
                "this pinhole was built without ROS 2 support; build it with `cargo build \
                 --release --features ros2` (or set `enabled = false`)",
            ));
        }
        if self.domain_id > 232 {
            return Err(Error::config(
                "ros2.domain_id",
                format!("{} is outside ROS 2's domain ids, 0 to 232", self.domain_id),
            ));
        }
        if rmw::normalize_namespace(&self.namespace).is_none() {
            return Err(Error::config(
                "ros2.namespace",
                format!(
                    "`{}` is not a ROS namespace: `/`, or `/` and names of letters, digits and \
                     `_` (not starting with a digit) separated by `/`",
                    self.namespace
                ),
            ));
        }
        if !rmw::check_name_part(&self.node_name) {
            return Err(Error::config(
                "ros2.node_name",
                format!(
                    "`{}` is not a ROS node name: letters, digits and `_`, not starting with a \
                     digit",
                    self.node_name
                ),
            ));
        }
        self.mode()?;
        self.qos()?;
        if self.mode()? == Mode::Client && self.connect.is_empty() {
            return Err(Error::config(
                "ros2.connect",
                "a client needs a router to connect to, e.g. [\"tcp/127.0.0.1:7447\"] \
                 (rmw_zenohd), or use mode = \"peer\" with `listen`",
            ));
        }
        if self.mode()? == Mode::Client && !self.listen.is_empty() {
            return Err(Error::config(
                "ros2.listen",
                "a Zenoh client does not listen; use mode = \"peer\" to accept readers directly",
            ));
        }
        for (key, list) in [
            ("ros2.connect", &self.connect),
            ("ros2.listen", &self.listen),
        ] {
            for e in list {
                let host = endpoint_host(e).ok_or_else(|| {
                    Error::config(
                        key,
                        format!(
                            "`{e}` is not a TCP endpoint; write for example \
                             \"tcp/127.0.0.1:7447\" or \"tcp/[::1]:7447\""
                        ),
                    )
                })?;
                if key == "ros2.listen" && !host.is_loopback() && !self.allow_remote {
                    return Err(Error::config(
                        key,
                        format!(
                            "`{e}` is reachable from other hosts and anyone who connects gets \
                             the frames; use a loopback address, or set `ros2.allow_remote = \
                             true` if that is what you want"
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    pub fn mode(&self) -> Result<Mode> {
        match self.mode.as_str() {
            "client" => Ok(Mode::Client),
            "peer" => Ok(Mode::Peer),
            other => Err(Error::config(
                "ros2.mode",
                format!("`{other}` is not a mode: use \"client\" or \"peer\""),
            )),
        }
    }

    pub fn qos(&self) -> Result<rmw::Qos> {
        let reliability = match self.reliability.as_str() {
            "best_effort" => rmw::Reliability::BestEffort,
            "reliable" => rmw::Reliability::Reliable,
            other => {
                return Err(Error::config(
                    "ros2.reliability",
                    format!("`{other}` is not a reliability: use \"best_effort\" or \"reliable\""),
                ))
            }
        };
        if self.depth == 0 || self.depth > 1000 {
            return Err(Error::config("ros2.depth", "must be 1 to 1000"));
        }
        Ok(rmw::Qos {
            reliability,
            depth: self.depth,
        })
    }

    /// The namespace in its fully-qualified form.
    pub fn namespace(&self) -> String {
        rmw::normalize_namespace(&self.namespace).unwrap_or_else(|| "/".into())
    }
}

/// The address of a `tcp/IP:PORT` endpoint (host names are refused, as for `[metrics]`, so
/// the loopback check does not depend on the resolver).
fn endpoint_host(endpoint: &str) -> Option<std::net::IpAddr> {
    let rest = endpoint.strip_prefix("tcp/")?;
    // Zenoh endpoints may carry `?metadata` or `#config` after the address.
    let addr = rest.split(['?', '#']).next()?;
    addr.parse::<std::net::SocketAddr>().ok().map(|a| a.ip())
}

/// Per camera, in its `[publish]` table: whether it goes to ROS 2 and its coordinate frame.
pub fn default_frame_id(camera: &str) -> String {
    format!("{camera}_optical_frame")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn on() -> Ros2Config {
        Ros2Config {
            enabled: true,
            ..Ros2Config::default()
        }
    }

    #[test]
    fn defaults_are_a_loopback_client_of_rmw_zenohd() {
        let c = Ros2Config::default();
        assert_eq!(c.connect, ["tcp/127.0.0.1:7447"]);
        assert_eq!(c.mode().unwrap(), Mode::Client);
        if cfg!(feature = "ros2") {
            on().validate().unwrap();
        } else {
            let e = on().validate().unwrap_err().to_string();
            assert!(e.contains("--features ros2"), "{e}");
        }
    }

    #[cfg(feature = "ros2")]
    #[test]
    fn bad_keys_are_named() {
        let cases: Vec<(Ros2Config, &str)> = vec![
            (
                Ros2Config {
                    domain_id: 233,
                    ..on()
                },
                "ros2.domain_id",
            ),
            (
                Ros2Config {
                    namespace: "/a b".into(),
                    ..on()
                },
                "ros2.namespace",
            ),
            (
                Ros2Config {
                    node_name: "9lives".into(),
                    ..on()
                },
                "ros2.node_name",
            ),
            (
                Ros2Config {
                    mode: "router".into(),
                    ..on()
                },
                "ros2.mode",
            ),
            (
                Ros2Config {
                    reliability: "sometimes".into(),
                    ..on()
                },
                "ros2.reliability",
            ),
            (Ros2Config { depth: 0, ..on() }, "ros2.depth"),
            (
                Ros2Config {
                    connect: vec!["udp/1.2.3.4:7447".into()],
                    ..on()
                },
                "ros2.connect",
            ),
            (
                Ros2Config {
                    mode: "peer".into(),
                    listen: vec!["tcp/0.0.0.0:7447".into()],
                    ..on()
                },
                "ros2.listen",
            ),
            (
                Ros2Config {
                    listen: vec!["tcp/127.0.0.1:7448".into()],
                    ..on()
                },
                "ros2.listen",
            ),
        ];
        for (c, key) in cases {
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(key), "{key}: {e}");
        }
        Ros2Config {
            mode: "peer".into(),
            connect: vec![],
            listen: vec!["tcp/10.0.0.1:7447".into()],
            allow_remote: true,
            ..on()
        }
        .validate()
        .unwrap();
        Ros2Config {
            connect: vec!["tcp/[::1]:7447#iface=lo".into()],
            ..on()
        }
        .validate()
        .unwrap();
    }
}
