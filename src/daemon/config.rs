//! The daemon's config file: cameras (`[[camera]]`), each a full single-camera `Config` made
//! from the file's top-level sections (the defaults every camera shares) with the camera's own
//! tables laid over them key by key, plus the daemon-wide `[daemon]`, `[metrics]`, `[ros2]` and
//! `[foxglove]` sections.
//!
//! A file without `[[camera]]` is one camera named by `publish.camera`, so every single-camera
//! config keeps working. Errors name the camera and the key (`camera front: isp.demosaic: ...`)
//! because in a file with eight cameras "unknown variant" alone does not say where to look.

use std::path::Path;

use serde::Deserialize;

use crate::config::Config;
use crate::error::{Error, Result};

/// Daemon-wide settings (`[daemon]`).
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct DaemonSettings {
    /// Band workers shared by every camera's heavy stages (0: one per core).
    pub workers: usize,
}

impl DaemonSettings {
    /// The shared band workers to start.
    pub fn worker_threads(&self) -> usize {
        match self.workers {
            0 => std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(2),
            n => n,
        }
        .clamp(1, crate::graph::bands::MAX_BANDS)
    }
}

/// One camera: its name (service names `pinhole/<name>/...`) and its full config.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraConfig {
    pub name: String,
    pub config: Config,
}

/// The whole file.
#[derive(Clone, Debug, PartialEq)]
pub struct DaemonConfig {
    pub cameras: Vec<CameraConfig>,
    pub daemon: DaemonSettings,
    pub metrics: crate::metrics::MetricsConfig,
    pub ros2: crate::ros2::Ros2Config,
    pub foxglove: crate::view::FoxgloveConfig,
}

/// Keys a camera table may have besides the sections of `Config`.
const CAMERA_KEYS: &[&str] = &["name"];
/// Sections a camera may override (those of `Config`).
const SECTIONS: &[&str] = &["source", "isp", "graph", "output", "publish"];

impl DaemonConfig {
    /// Reads and checks the file; relative paths are relative to it.
    pub fn load(path: &Path) -> Result<Self> {
        let mut cfg = crate::config::parse_file(path, Self::parse)?;
        if let Some(dir) = path.parent() {
            for c in &mut cfg.cameras {
                c.config.resolve_paths(dir);
            }
        }
        Ok(cfg)
    }

    pub fn parse(text: &str) -> Result<Self> {
        let mut doc: toml::Table = toml::from_str(text)
            .map_err(|e| Error::config("(document)", e.to_string().trim_end().to_string()))?;
        let daemon = match doc.remove("daemon") {
            Some(v) => DaemonSettings::deserialize(v)
                .map_err(|e| Error::config(key_of(&e, "daemon"), clean(&e)))?,
            None => DaemonSettings::default(),
        };
        let metrics = match doc.remove("metrics") {
            Some(v) => crate::metrics::MetricsConfig::deserialize(v)
                .map_err(|e| Error::config(key_of(&e, "metrics"), clean(&e)))?,
            None => crate::metrics::MetricsConfig::default(),
        };
        metrics.validate()?;
        let ros2 = match doc.remove("ros2") {
            Some(v) => crate::ros2::Ros2Config::deserialize(v)
                .map_err(|e| Error::config(key_of(&e, "ros2"), clean(&e)))?,
            None => crate::ros2::Ros2Config::default(),
        };
        ros2.validate()?;
        let foxglove = match doc.remove("foxglove") {
            Some(v) => crate::view::FoxgloveConfig::deserialize(v)
                .map_err(|e| Error::config(key_of(&e, "foxglove"), clean(&e)))?,
            None => crate::view::FoxgloveConfig::default(),
        };
        foxglove.validate()?;
        if daemon.workers > crate::graph::bands::MAX_BANDS {
            return Err(Error::config(
                "daemon.workers",
                format!(
                    "must be 0 (one per core) to {}",
                    crate::graph::bands::MAX_BANDS
                ),
            ));
        }
        let listed = doc.remove("camera");
        let defaults = doc;
        let cameras = match listed {
            None => {
                let config = Config::from_table(defaults.clone())?;
                vec![CameraConfig {
                    name: config.publish.camera.clone(),
                    config,
                }]
            }
            Some(toml::Value::Array(list)) => {
                if list.is_empty() {
                    return Err(Error::config(
                        "camera",
                        "the list of cameras is empty: add a [[camera]] table with a name",
                    ));
                }
                let mut out = Vec::with_capacity(list.len());
                for (i, item) in list.into_iter().enumerate() {
                    out.push(camera_from(i, item, &defaults)?);
                }
                out
            }
            Some(_) => {
                return Err(Error::config(
                    "camera",
                    "must be a list of tables: write each camera as [[camera]]",
                ))
            }
        };
        let cfg = Self {
            cameras,
            daemon,
            metrics,
            ros2,
            foxglove,
        };
        cfg.check_cameras()?;
        cfg.check_ros2_names()?;
        Ok(cfg)
    }

    /// The cameras going to ROS 2 have names ROS accepts in a topic, and sane frame ids.
    fn check_ros2_names(&self) -> Result<()> {
        for c in &self.cameras {
            let p = &c.config.publish;
            if let Some(f) = &p.frame_id {
                if f.is_empty() || f.len() > 256 || f.chars().any(|ch| ch.is_control()) {
                    return Err(Error::config(
                        "publish.frame_id",
                        format!("camera {}: 1 to 256 printable characters", c.name),
                    ));
                }
            }
            if self.ros2.enabled && p.ros2 && !crate::ros2::rmw::check_name_part(&c.name) {
                return Err(Error::config(
                    "camera.name",
                    format!(
                        "camera `{}` goes to ROS 2 (its topics are /<namespace>/{}/...), but ROS \
                         names are letters, digits and `_`, not starting with a digit; rename \
                         it, or set `publish.ros2 = false` for it",
                        c.name, c.name
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Names are unique and valid; no two cameras open the same device.
    fn check_cameras(&self) -> Result<()> {
        let mut names = std::collections::HashSet::new();
        let mut devices = std::collections::HashMap::new();
        for c in &self.cameras {
            crate::share::validate_camera_name(&c.name)
                .map_err(|e| Error::config("camera.name", e.to_string()))?;
            // Checked here rather than when the camera's plan is made, so that a typo is a
            // refused config (at start or reload), not a camera failing over and over.
            if crate::isp::demosaic::Method::parse(&c.config.isp.demosaic).is_none() {
                let known: Vec<&str> = crate::isp::demosaic::Method::ALL
                    .iter()
                    .map(|m| m.name())
                    .collect();
                return Err(Error::config(
                    format!("camera {}: isp.demosaic", c.name),
                    format!(
                        "`{}` is not a demosaic method: use one of {}, or quality",
                        c.config.isp.demosaic,
                        known.join(", ")
                    ),
                ));
            }
            if !names.insert(c.name.as_str()) {
                return Err(Error::config(
                    "camera.name",
                    format!("two cameras are named `{}`: names must be unique", c.name),
                ));
            }
            if let Some(v) = &c.config.source.v4l2 {
                let node =
                    v.id.clone()
                        .or_else(|| v.device.as_ref().map(|d| d.display().to_string()));
                if let Some(node) = node {
                    if let Some(other) = devices.insert(node.clone(), c.name.clone()) {
                        return Err(Error::config(
                            format!("camera {}: source.v4l2", c.name),
                            format!("`{node}` is also camera `{other}`'s: a device streams to one camera"),
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    pub fn camera(&self, name: &str) -> Option<&CameraConfig> {
        self.cameras.iter().find(|c| c.name == name)
    }
}

/// The i-th `[[camera]]` table laid over the defaults.
fn camera_from(i: usize, item: toml::Value, defaults: &toml::Table) -> Result<CameraConfig> {
    let where_ = format!("camera[{i}]");
    let toml::Value::Table(mut table) = item else {
        return Err(Error::config(where_, "must be a table ([[camera]])"));
    };
    let name = match table.remove("name") {
        Some(toml::Value::String(s)) => s,
        Some(_) => return Err(Error::config(format!("{where_}.name"), "must be a string")),
        None => {
            return Err(Error::config(
                format!("{where_}.name"),
                "every camera needs a name (its services are pinhole/<name>/...)",
            ))
        }
    };
    if let Some(k) = table
        .keys()
        .find(|k| !SECTIONS.contains(&k.as_str()) && !CAMERA_KEYS.contains(&k.as_str()))
    {
        return Err(Error::config(
            format!("camera {name}: {k}"),
            format!(
                "unknown key; a camera has a name and the sections {}",
                SECTIONS.join(", ")
            ),
        ));
    }
    let mut merged = defaults.clone();
    overlay(&mut merged, table);
    // The camera's name is its publish name.
    let publish = merged
        .entry("publish")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    if let toml::Value::Table(p) = publish {
        p.insert("camera".into(), toml::Value::String(name.clone()));
        // A listed camera is there to be published.
        p.entry("enabled").or_insert(toml::Value::Boolean(true));
    }
    let config = Config::from_table(merged).map_err(|e| match e {
        Error::Config { key, message } => Error::Config {
            key: format!("camera {name}: {key}"),
            message,
        },
        other => other,
    })?;
    Ok(CameraConfig { name, config })
}

/// Lays `top` over `base`: tables merge key by key, anything else replaces.
fn overlay(base: &mut toml::Table, top: toml::Table) {
    for (k, v) in top {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(t)) => overlay(b, t),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

fn key_of(e: &toml::de::Error, section: &str) -> String {
    match e.message().split('`').nth(1) {
        Some(k) => format!("{section}.{k}"),
        None => section.to_string(),
    }
}

fn clean(e: &toml::de::Error) -> String {
    e.message().trim_end().to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_single_camera_file_is_one_camera() {
        let c = DaemonConfig::parse("[publish]\ncamera = \"left\"\n").unwrap();
        assert_eq!(c.cameras.len(), 1);
        assert_eq!(c.cameras[0].name, "left");
        assert_eq!(
            c.cameras[0].config,
            Config::parse("[publish]\ncamera = \"left\"\n").unwrap()
        );
    }

    #[test]
    fn cameras_inherit_the_defaults_key_by_key() {
        let c = DaemonConfig::parse(
            "[isp]\ndemosaic = \"bilinear\"\ngamma = \"linear\"\n\
             [[camera]]\nname = \"a\"\n[camera.isp]\ngamma = \"srgb\"\n\
             [[camera]]\nname = \"b\"\n",
        )
        .unwrap();
        let a = &c.camera("a").unwrap().config;
        let b = &c.camera("b").unwrap().config;
        assert_eq!(a.isp.demosaic, b.isp.demosaic);
        assert_eq!(a.isp.gamma, crate::config::Gamma::Srgb);
        assert_eq!(b.isp.gamma, crate::config::Gamma::Linear);
        assert_eq!(a.publish.camera, "a");
        assert_eq!(b.publish.camera, "b");
    }

    #[test]
    fn errors_name_the_camera_and_the_key() {
        let e = DaemonConfig::parse(
            "[[camera]]\nname = \"front\"\n[camera.isp]\ndemosaic = \"magic\"\n",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("camera front") && e.contains("demosaic"), "{e}");
        let e = DaemonConfig::parse("[[camera]]\nname = \"a\"\n[[camera]]\nname = \"a\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("unique"), "{e}");
        let e = DaemonConfig::parse("[[camera]]\n[camera.isp]\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("needs a name"), "{e}");
        let e = DaemonConfig::parse("[[camera]]\nname = \"a\"\nsauce = 1\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("sauce"), "{e}");
        let e = DaemonConfig::parse("[[camera]]\nname = \"a b\"\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("publish.camera") && e.contains("characters"),
            "{e}"
        );
        let e = DaemonConfig::parse("[daemon]\nworkers = 1000\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("daemon.workers"), "{e}");
    }

    #[test]
    fn two_cameras_cannot_share_a_device() {
        let e = DaemonConfig::parse(
            "[[camera]]\nname = \"a\"\n[camera.source.v4l2]\ndevice = \"/dev/video0\"\n\
             [[camera]]\nname = \"b\"\n[camera.source.v4l2]\ndevice = \"/dev/video0\"\n",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("/dev/video0") && e.contains("camera `a`"), "{e}");
    }

    #[test]
    fn foxglove_section_is_checked_by_key() {
        let c = DaemonConfig::parse("[foxglove]\nlisten = \"127.0.0.1:8765\"\n").unwrap();
        assert_eq!(c.foxglove.listen.as_deref(), Some("127.0.0.1:8765"));
        assert_eq!(
            DaemonConfig::parse("").unwrap().foxglove,
            crate::view::FoxgloveConfig::default()
        );
        let e = DaemonConfig::parse("[foxglove]\nlisten = \"0.0.0.0:8765\"\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("foxglove.listen") && e.contains("allow_remote"),
            "{e}"
        );
        let c = DaemonConfig::parse("[foxglove]\nlisten = \"0.0.0.0:8765\"\nallow_remote = true\n");
        assert!(c.is_ok());
        let e = DaemonConfig::parse("[foxglove]\nlisen = \"127.0.0.1:8765\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("foxglove.lisen"), "{e}");
        let e = DaemonConfig::parse("[foxglove]\nlisten = 8765\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("foxglove"), "{e}");
    }
}
