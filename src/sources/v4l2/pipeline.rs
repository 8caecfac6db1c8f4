//! A media-controller capture pipeline: the chain from a sensor sub-device to the video node,
//! set up the way the kernel requires before the node will stream.
//!
//! A node with `V4L2_CAP_IO_MC` (unicam, rp1-cfe, Tegra VI, vimc's capture nodes) takes its
//! data from whatever the links feed it, and `VIDIOC_STREAMON` fails with `EPIPE` unless every
//! link on the chain is enabled and every pad on it carries the format the video node writes.
//! The pipeline handler here does what libcamera's does for a simple pipeline: it finds the
//! sensor upstream, enables the links, picks a bus format from what the *sensor* enumerates,
//! sets it on the sensor's source pad, carries it through each entity on the way, and tells
//! the caller which pixel format and size to set on the video node. The sensor's controls
//! (exposure, gain, flips, blanking) live on its sub-device node, which this keeps open.

use std::fs::File;
use std::io;
use std::os::fd::AsRawFd;
use std::path::PathBuf;

use super::ioctl::{self, ControlDesc};
use super::media::{self, PadFormat, SizeRange};
use crate::error::{Error, Result};
use crate::sources::fourcc;
use crate::sources::mc::{self, BusKind, Path, Topology};

/// `V4L2_CAP_IO_MC`: the node's input is set up through the media controller.
pub const CAP_IO_MC: u32 = 0x2000_0000;

/// A sub-device node on the chain, open for its pad formats and controls.
pub struct Subdev {
    pub entity: mc::Entity,
    pub path: PathBuf,
    pub file: File,
}

impl Subdev {
    pub fn fd(&self) -> i32 {
        self.file.as_raw_fd()
    }
}

/// What the sensor can send: each bus code with its frame sizes.
#[derive(Clone, Debug)]
pub struct SensorOffer {
    pub code: u32,
    pub sizes: Vec<SizeRange>,
}

/// The formats chosen for one stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Chosen {
    /// The bus code the sensor sends.
    pub code: u32,
    /// The bus format arriving at the video node (the same unless an entity converts).
    pub at_node: PadFormat,
    /// The pixel format to set on the video node.
    pub fourcc: u32,
}

pub struct MediaPipeline {
    pub media_path: PathBuf,
    pub media: File,
    pub info: media::MediaInfo,
    pub topology: Topology,
    pub path: Path,
    /// The sensor's sub-device (first) and those of the entities between it and the node.
    pub subdevs: Vec<Subdev>,
    /// Links into other branches that `open` disabled (see `prune_branches`).
    pub pruned: Vec<String>,
}

fn os(what: &str, e: io::Error) -> Error {
    Error::Invalid(format!("{what}: {e}"))
}

impl MediaPipeline {
    /// The pipeline behind a capture node, if the node is media-controller centric (`None`
    /// for nodes like vivid's or a UVC webcam's that configure their own input). `sensor`
    /// picks among several sensors by entity name.
    pub fn open(video_fd: i32, caps: u32, sensor: Option<&str>) -> Result<Option<Self>> {
        let Some(mut p) = Self::discover(video_fd, caps, sensor)? else {
            return Ok(None);
        };
        p.enable_links()?;
        p.pruned = p.prune_branches()?;
        Ok(Some(p))
    }

    /// Finds the pipeline and opens its sub-devices without changing anything (for
    /// listings).
    pub fn discover(video_fd: i32, caps: u32, sensor: Option<&str>) -> Result<Option<Self>> {
        if caps & CAP_IO_MC == 0 {
            return Ok(None);
        }
        // SAFETY: the descriptor belongs to the caller's open node for this whole call; the
        // duplicate is closed when `dup` is dropped.
        let dup = unsafe { libc::fcntl(video_fd, libc::F_DUPFD_CLOEXEC, 0) };
        if dup < 0 {
            return Err(os(
                "duplicating the video node's descriptor",
                io::Error::last_os_error(),
            ));
        }
        // SAFETY: `dup` is a fresh descriptor nobody else owns.
        let video: File = unsafe { std::os::fd::FromRawFd::from_raw_fd(dup) };
        let (media_path, media, topology) = media::media_of(&video)
            .map_err(|e| os("looking for the node's media device", e))?
            .ok_or_else(|| {
                Error::Invalid(
                    "the node says its input is set through a media controller, but no /dev/media* lists it (is the user in the `video` group for /dev/media*?)".into(),
                )
            })?;
        let info = media::device_info(media.as_raw_fd())
            .map_err(|e| os(&format!("{}: device info", media_path.display()), e))?;
        let (major, minor) = media::devnum(&video).map_err(|e| os("fstat", e))?;
        let entity = topology
            .entity_of_devnode(major, minor)
            .ok_or_else(|| Error::Invalid("the video node is not in its media graph".into()))?
            .clone();
        let path = topology
            .path_to_sensor(entity.id, sensor)
            .map_err(|e| Error::Invalid(format!("{}: {e}", media_path.display())))?;
        let mut subdevs = Vec::new();
        let mut on_path: Vec<&mc::Entity> = vec![&path.sensor];
        for h in &path.hops {
            if h.sink.entity != path.video.id {
                if let Some(e) = topology.entity(h.sink.entity) {
                    on_path.push(e);
                }
            }
        }
        for e in on_path {
            let Some((maj, min)) = topology.devnode_of_entity(e.id) else {
                if e.id == path.sensor.id {
                    return Err(Error::Invalid(format!(
                        "{}: the sensor `{}` has no sub-device node (/dev/v4l-subdev*); the driver must be built with V4L2 sub-device user-space API",
                        media_path.display(),
                        e.name
                    )));
                }
                continue; // an entity the kernel configures itself
            };
            let dev = media::devnode_path(maj, min).ok_or_else(|| {
                Error::Invalid(format!("no /dev node for `{}` ({maj}:{min})", e.name))
            })?;
            let file = media::open_node(&dev).map_err(|err| {
                os(
                    &format!(
                        "{}: cannot open the sub-device of `{}` (is the user in the `video` group?)",
                        dev.display(),
                        e.name
                    ),
                    err,
                )
            })?;
            subdevs.push(Subdev {
                entity: e.clone(),
                path: dev,
                file,
            });
        }
        Ok(Some(Self {
            media_path,
            media,
            info,
            topology,
            path,
            subdevs,
            pruned: Vec::new(),
        }))
    }

    pub fn sensor(&self) -> &Subdev {
        &self.subdevs[0]
    }

    /// Enables every link of the chain, first disabling a rival link into the same sink pad.
    fn enable_links(&self) -> Result<()> {
        let fd = self.media.as_raw_fd();
        for h in &self.path.hops {
            if h.link.enabled() {
                continue;
            }
            for r in self.topology.rivals(h.sink.id, h.link.id) {
                let (Some(s), Some(k)) = (self.topology.pad(r.source), self.topology.pad(r.sink))
                else {
                    continue;
                };
                media::setup_link(fd, (s.entity, s.index), (k.entity, k.index), false).map_err(
                    |e| {
                        os(
                            &format!("{}: disabling link {}", self.media_path.display(), r.id),
                            e,
                        )
                    },
                )?;
            }
            media::setup_link(
                fd,
                (h.source.entity, h.source.index),
                (h.sink.entity, h.sink.index),
                true,
            )
            .map_err(|e| {
                os(
                    &format!(
                        "{}: enabling the link {} → {}",
                        self.media_path.display(),
                        self.entity_name(h.source.entity),
                        self.entity_name(h.sink.entity)
                    ),
                    e,
                )
            })?;
        }
        Ok(())
    }

    /// Disables the changeable links that carry the sensor's stream into branches other than
    /// ours (libcamera's simple pipeline handler does the same): the kernel validates every
    /// enabled link of the connected graph at STREAMON, so a branch whose entities we do not
    /// configure (vimc's debayer feeding its scaler and a second capture node) would refuse
    /// our stream. Only links reached from our sensor are touched: another sensor's chain on
    /// the same media device keeps its links. Returns what was disabled, for the log.
    pub fn prune_branches(&self) -> Result<Vec<String>> {
        let t = &self.topology;
        let fd = self.media.as_raw_fd();
        let on_path = |id: u32| self.path.hops.iter().any(|h| h.link.id == id);
        let mut reached = vec![self.path.sensor.id];
        let mut i = 0;
        let mut disabled = Vec::new();
        while i < reached.len() {
            let e = reached[i];
            i += 1;
            for l in t.links.iter().filter(|l| l.is_data() && l.enabled()) {
                let (Some(src), Some(sink)) = (t.pad(l.source), t.pad(l.sink)) else {
                    continue;
                };
                if src.entity != e {
                    continue;
                }
                if !on_path(l.id) && !l.immutable() {
                    media::setup_link(
                        fd,
                        (src.entity, src.index),
                        (sink.entity, sink.index),
                        false,
                    )
                    .map_err(|err| {
                        os(
                            &format!("{}: disabling link {}", self.media_path.display(), l.id),
                            err,
                        )
                    })?;
                    disabled.push(format!(
                        "\"{}\":{} -> \"{}\":{}",
                        self.entity_name(src.entity),
                        src.index,
                        self.entity_name(sink.entity),
                        sink.index
                    ));
                    continue;
                }
                if !reached.contains(&sink.entity) {
                    reached.push(sink.entity);
                }
            }
        }
        Ok(disabled)
    }

    fn entity_name(&self, id: u32) -> &str {
        self.topology.entity(id).map_or("?", |e| e.name.as_str())
    }

    fn subdev_of(&self, entity: u32) -> Option<&Subdev> {
        self.subdevs.iter().find(|s| s.entity.id == entity)
    }

    /// The sensor's source pad (on the chain).
    fn sensor_pad(&self) -> u32 {
        self.path.hops.first().map_or(0, |h| h.source.index)
    }

    /// What the sensor enumerates on its source pad.
    pub fn sensor_offer(&self) -> Result<Vec<SensorOffer>> {
        let fd = self.sensor().fd();
        let pad = self.sensor_pad();
        let codes = media::enum_codes(fd, pad).map_err(|e| {
            os(
                &format!(
                    "{}: listing the sensor's bus formats",
                    self.sensor().path.display()
                ),
                e,
            )
        })?;
        Ok(codes
            .into_iter()
            .map(|code| SensorOffer {
                code,
                sizes: media::enum_sizes(fd, pad, code).unwrap_or_default(),
            })
            .collect())
    }

    /// Picks the bus format and size, sets them on every pad of the chain, and says which
    /// pixel format the video node must be given. `wanted` is the config's pixel format (a
    /// RAW fourcc names its bus code), `size` the config's size; without them the deepest RAW
    /// format the sensor and the node share, at the sensor's current size.
    pub fn configure(
        &self,
        video_fd: i32,
        buf_type: u32,
        wanted: Option<u32>,
        size: Option<(u32, u32)>,
    ) -> Result<Chosen> {
        let offer = self.sensor_offer()?;
        let current = media::get_pad_format(self.sensor().fd(), self.sensor_pad()).ok();
        let mut pairs: Vec<(u32, u32)> = Vec::new(); // (bus code, fourcc)
        for o in &offer {
            // Compressed Bayer and bus serialisations are listed, never chosen.
            let Some(b) = mc::bus_format(o.code).filter(|b| b.kind != BusKind::Other) else {
                continue;
            };
            let from_node = media::pixel_formats_from_code(video_fd, buf_type, o.code)
                .map_err(|e| os("listing the node's pixel formats", e))?;
            let fourccs: Vec<u32> = match (b.kind, from_node) {
                // The node filters by code: believe it, keeping what pinhole reads.
                (_, Some(list)) => list
                    .into_iter()
                    .filter(|f| fourcc::classify(*f).is_some())
                    .filter(|f| {
                        b.kind == BusKind::Developed
                            || mc::bus_code_for_pixel_format(*f) == Some(o.code)
                    })
                    .collect(),
                (BusKind::Raw(..), None) => mc::pixel_formats_for(o.code),
                (BusKind::Developed | BusKind::Other, None) => Vec::new(),
            };
            pairs.extend(fourccs.into_iter().map(|f| (o.code, f)));
        }
        let described = || describe_offer(&offer);
        let (code, fourcc) = match wanted {
            Some(w) => *pairs.iter().find(|(_, f)| *f == w).ok_or_else(|| {
                Error::config(
                    "source.v4l2.format",
                    format!(
                        "the sensor `{}` and the node cannot give `{}`; the sensor sends {}",
                        self.path.sensor.name,
                        fourcc::name(w).trim_end(),
                        described()
                    ),
                )
            })?,
            None => *pairs
                .iter()
                .max_by_key(|(c, f)| {
                    (
                        fourcc::preference(*f).unwrap_or(0),
                        // The sensor's current code first among equals.
                        current.is_some_and(|p| p.code == *c),
                    )
                })
                .ok_or_else(|| {
                    Error::Invalid(format!(
                        "the sensor `{}` sends no format pinhole reads through this node; it sends {}",
                        self.path.sensor.name,
                        described()
                    ))
                })?,
        };
        let sizes = &offer
            .iter()
            .find(|o| o.code == code)
            .map(|o| o.sizes.clone())
            .unwrap_or_default();
        let (w, h) = match size {
            Some(s) => {
                if !sizes.is_empty() && !sizes.iter().any(|r| fits(r, s)) {
                    return Err(Error::config(
                        "source.v4l2.size",
                        format!(
                            "the sensor `{}` has no {}x{} mode for {}; it offers {}",
                            self.path.sensor.name,
                            s.0,
                            s.1,
                            mc::bus_name(code),
                            describe_sizes(sizes)
                        ),
                    ));
                }
                s
            }
            None => match current {
                Some(p)
                    if sizes.is_empty() || sizes.iter().any(|r| fits(r, (p.width, p.height))) =>
                {
                    (p.width, p.height)
                }
                _ => sizes
                    .iter()
                    .map(|r| r.max)
                    .max_by_key(|&(w, h)| w * h)
                    .unwrap_or((640, 480)),
            },
        };
        let at_node = self.propagate(PadFormat {
            code,
            width: w,
            height: h,
        })?;
        let fourcc = if at_node.code == code {
            fourcc
        } else {
            // An entity on the way converted (a debayer): take the node's format for it.
            pairs
                .iter()
                .find(|(c, _)| *c == at_node.code)
                .map(|p| p.1)
                .or_else(|| {
                    media::pixel_formats_from_code(video_fd, buf_type, at_node.code)
                        .ok()
                        .flatten()
                        .and_then(|l| l.into_iter().find(|f| fourcc::classify(*f).is_some()))
                })
                .ok_or_else(|| {
                    Error::Invalid(format!(
                        "the chain turns {} into {}, which the node cannot write in a format pinhole reads",
                        mc::bus_name(code),
                        mc::bus_name(at_node.code)
                    ))
                })?
        };
        Ok(Chosen {
            code,
            at_node,
            fourcc,
        })
    }

    /// Sets `fmt` on the sensor's source pad and carries what it settled on through each
    /// entity of the chain (sink pad, then the source pad toward the node). Returns the
    /// format arriving at the video node.
    fn propagate(&self, fmt: PadFormat) -> Result<PadFormat> {
        let sensor = self.sensor();
        let mut f = media::set_pad_format(sensor.fd(), self.sensor_pad(), fmt).map_err(|e| {
            os(
                &format!(
                    "{}: setting the sensor's format {}",
                    sensor.path.display(),
                    show(fmt)
                ),
                e,
            )
        })?;
        if f.code != fmt.code || (f.width, f.height) != (fmt.width, fmt.height) {
            return Err(Error::Invalid(format!(
                "the sensor `{}` was asked for {} and settled on {}",
                self.path.sensor.name,
                show(fmt),
                show(f)
            )));
        }
        self.feed_branches(self.path.sensor.id, self.sensor_pad(), f);
        for (i, h) in self.path.hops.iter().enumerate() {
            if h.sink.entity == self.path.video.id {
                break;
            }
            let Some(sd) = self.subdev_of(h.sink.entity) else {
                continue;
            };
            let got = media::set_pad_format(sd.fd(), h.sink.index, f).map_err(|e| {
                os(
                    &format!("{}: setting sink pad {}", sd.path.display(), h.sink.index),
                    e,
                )
            })?;
            if got != f {
                return Err(Error::Invalid(format!(
                    "`{}` takes {} on its sink pad {} but not {}",
                    sd.entity.name,
                    show(got),
                    h.sink.index,
                    show(f)
                )));
            }
            let out_pad = self
                .path
                .hops
                .get(i + 1)
                .map(|n| n.source.index)
                .unwrap_or(0);
            let now = media::get_pad_format(sd.fd(), out_pad)
                .map_err(|e| os(&format!("{}: reading pad {out_pad}", sd.path.display()), e))?;
            // A pass-through entity (a CSI-2 receiver) must send what it receives; one that
            // converts (a debayer) keeps its own code but takes the size.
            let want = PadFormat {
                code: if mc::same_family(now.code, f.code) {
                    f.code
                } else {
                    now.code
                },
                width: f.width,
                height: f.height,
            };
            f = if now == want {
                now
            } else {
                media::set_pad_format(sd.fd(), out_pad, want).unwrap_or(now)
            };
            self.feed_branches(h.sink.entity, out_pad, f);
        }
        Ok(f)
    }

    /// Gives `f` to the sink pads of the other enabled links leaving (entity, pad), and so on
    /// down each branch: the kernel validates every enabled link of the connected graph at
    /// STREAMON, so a branch we do not stream from (vimc's sensor also feeds its debayer and,
    /// through it, the scaler) must match too. Each branch entity's source pads are carried
    /// on with whatever format its driver derived from the new sink format. Best effort: a
    /// branch that will not take a format is left for STREAMON to judge.
    fn feed_branches(&self, entity: u32, pad: u32, f: PadFormat) {
        self.feed(entity, pad, f, 0);
    }

    fn feed(&self, entity: u32, pad: u32, f: PadFormat, depth: usize) {
        const DEEPEST: usize = 8;
        let t = &self.topology;
        let Some(src) = t.pads.iter().find(|p| p.entity == entity && p.index == pad) else {
            return;
        };
        for l in t
            .links
            .iter()
            .filter(|l| l.is_data() && l.enabled() && l.source == src.id)
        {
            if self.path.hops.iter().any(|h| h.link.id == l.id) {
                continue;
            }
            let Some(sink) = t.pad(l.sink) else { continue };
            if t.entity(sink.entity)
                .is_some_and(|e| e.function == mc::FUNCTION_IO_V4L)
            {
                continue; // another capture node: its own format is its user's business
            }
            let Some(node) = t
                .devnode_of_entity(sink.entity)
                .and_then(|(a, b)| media::devnode_path(a, b))
            else {
                continue;
            };
            let Ok(file) = media::open_node(&node) else {
                continue;
            };
            let fd = file.as_raw_fd();
            if media::set_pad_format(fd, sink.index, f).is_err() || depth >= DEEPEST {
                continue;
            }
            for out in t
                .pads
                .iter()
                .filter(|p| p.entity == sink.entity && p.flags & mc::PAD_SOURCE != 0)
            {
                if let Ok(derived) = media::get_pad_format(fd, out.index) {
                    self.feed(sink.entity, out.index, derived, depth + 1);
                }
            }
        }
    }

    /// Says what is wrong when STREAMON failed with EPIPE: the formats along the chain.
    pub fn explain_mismatch(&self, node_fourcc: u32, node_size: (u32, u32)) -> String {
        let mut parts = Vec::new();
        for h in &self.path.hops {
            if let Some(sd) = self.subdev_of(h.source.entity) {
                if let Ok(f) = media::get_pad_format(sd.fd(), h.source.index) {
                    parts.push(format!(
                        "`{}` pad {} sends {}",
                        sd.entity.name,
                        h.source.index,
                        show(f)
                    ));
                }
            }
        }
        format!(
            "the formats along the pipeline do not match ({}; the video node writes `{}` {}x{}); set the node's format to match or let pinhole choose by leaving `format` and `size` out",
            parts.join(", "),
            fourcc::name(node_fourcc).trim_end(),
            node_size.0,
            node_size.1
        )
    }

    /// The controls of every sub-device on the chain, sensor first.
    pub fn controls(&self) -> Vec<(i32, ControlDesc)> {
        let mut out = Vec::new();
        for sd in &self.subdevs {
            if let Ok(list) = ioctl::query_controls(sd.fd()) {
                out.extend(list.into_iter().map(|c| (sd.fd(), c)));
            }
        }
        out
    }
}

/// One entity of a graph as `pinhole cameras --devices` shows it.
pub struct EntityReport {
    pub entity: mc::Entity,
    pub node: Option<PathBuf>,
    /// Each pad: index, flags, and its format when the entity is a sub-device we can read.
    pub pads: Vec<(u32, u32, Option<PadFormat>)>,
}

/// A media graph for listings: every entity, every data link, the chain to the sensor, what
/// the sensor sends and the sub-devices' controls.
pub struct MediaReport {
    pub media_path: PathBuf,
    pub info: media::MediaInfo,
    pub entities: Vec<EntityReport>,
    /// (source entity name, pad, sink entity name, pad, flags).
    pub links: Vec<(String, u32, String, u32, u32)>,
    pub chain: Vec<String>,
    pub sensor: String,
    pub sensor_offer: Vec<SensorOffer>,
    /// (sub-device path, control, current value).
    pub controls: Vec<(PathBuf, ControlDesc, Option<i64>)>,
}

impl MediaPipeline {
    /// Everything about the graph a user needs to see, read without changing it.
    pub fn report(&self) -> MediaReport {
        let t = &self.topology;
        let entities = t
            .entities
            .iter()
            .map(|e| {
                let node = t
                    .devnode_of_entity(e.id)
                    .and_then(|(a, b)| media::devnode_path(a, b));
                // Every sub-device's pads, also those off the chain (read only: G_FMT).
                let other = match (self.subdev_of(e.id), &node) {
                    (None, Some(n)) if e.function != mc::FUNCTION_IO_V4L => {
                        media::open_node(n).ok()
                    }
                    _ => None,
                };
                let fd = self
                    .subdev_of(e.id)
                    .map(Subdev::fd)
                    .or(other.as_ref().map(AsRawFd::as_raw_fd));
                let mut pads: Vec<(u32, u32, Option<PadFormat>)> = t
                    .pads
                    .iter()
                    .filter(|p| p.entity == e.id)
                    .map(|p| {
                        (
                            p.index,
                            p.flags,
                            fd.and_then(|fd| media::get_pad_format(fd, p.index).ok()),
                        )
                    })
                    .collect();
                pads.sort_by_key(|p| p.0);
                EntityReport {
                    entity: e.clone(),
                    node,
                    pads,
                }
            })
            .collect();
        let links = t
            .links
            .iter()
            .filter(|l| l.is_data())
            .filter_map(|l| {
                let (s, k) = (t.pad(l.source)?, t.pad(l.sink)?);
                Some((
                    self.entity_name(s.entity).to_string(),
                    s.index,
                    self.entity_name(k.entity).to_string(),
                    k.index,
                    l.flags,
                ))
            })
            .collect();
        let mut chain = vec![self.path.sensor.name.clone()];
        chain.extend(
            self.path
                .hops
                .iter()
                .map(|h| self.entity_name(h.sink.entity).to_string()),
        );
        let mut controls = Vec::new();
        for sd in &self.subdevs {
            for c in ioctl::query_controls(sd.fd()).unwrap_or_default() {
                let v = (c.kind.settable() && !c.disabled())
                    .then(|| ioctl::get_control(sd.fd(), c.id, c.kind).ok())
                    .flatten();
                controls.push((sd.path.clone(), c, v));
            }
        }
        MediaReport {
            media_path: self.media_path.clone(),
            info: self.info.clone(),
            entities,
            links,
            chain,
            sensor: self.path.sensor.name.clone(),
            sensor_offer: self.sensor_offer().unwrap_or_default(),
            controls,
        }
    }
}

fn fits(r: &SizeRange, (w, h): (u32, u32)) -> bool {
    (r.min.0..=r.max.0).contains(&w) && (r.min.1..=r.max.1).contains(&h)
}

fn show(f: PadFormat) -> String {
    format!("{} {}x{}", mc::bus_name(f.code), f.width, f.height)
}

pub fn describe_sizes(sizes: &[SizeRange]) -> String {
    if sizes.is_empty() {
        return "no sizes listed".into();
    }
    sizes
        .iter()
        .map(|r| {
            if r.min == r.max {
                format!("{}x{}", r.max.0, r.max.1)
            } else {
                format!("{}x{}..{}x{}", r.min.0, r.min.1, r.max.0, r.max.1)
            }
        })
        .collect::<Vec<_>>()
        .join(", ")
}

fn describe_offer(offer: &[SensorOffer]) -> String {
    if offer.is_empty() {
        return "nothing".into();
    }
    offer
        .iter()
        .map(|o| format!("{} ({})", mc::bus_name(o.code), describe_sizes(&o.sizes)))
        .collect::<Vec<_>>()
        .join(", ")
}
