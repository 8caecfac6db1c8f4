//! The media controller's graph as data: entities, pads, links and interfaces as
//! `MEDIA_IOC_G_TOPOLOGY` reports them, the walk from a capture node up to its sensor, and the
//! media-bus formats a sensor sends.
//!
//! On a SoC (a Raspberry Pi's unicam or rp1-cfe, a Jetson's VI, an i.MX or Rockchip ISP) the
//! `/dev/videoN` node is only the receiver's DMA engine: the sensor is another entity of the
//! same `/dev/mediaN`, reached through a chain of links (sensor → CSI-2 receiver → video node),
//! each with its own pad formats. Streaming works only when every link on that chain is enabled
//! and every pad on it carries the same bus format. Kept apart from the ioctls so the walk and
//! the format table are tested without a kernel (`sources::v4l2::media` fills these types).

use crate::frame::{BayerPattern, Packing, SampleLayout};

/// `MEDIA_PAD_FL_SINK`: data flows into the entity through this pad.
pub const PAD_SINK: u32 = 0x1;
/// `MEDIA_PAD_FL_SOURCE`.
pub const PAD_SOURCE: u32 = 0x2;
/// `MEDIA_LNK_FL_ENABLED`.
pub const LINK_ENABLED: u32 = 0x1;
/// `MEDIA_LNK_FL_IMMUTABLE`: always enabled, cannot be changed.
pub const LINK_IMMUTABLE: u32 = 0x2;
/// `MEDIA_LNK_FL_LINK_TYPE` mask and its values.
pub const LINK_TYPE_MASK: u32 = 0xf000_0000;
pub const LINK_DATA: u32 = 0;
pub const LINK_INTERFACE: u32 = 1 << 28;

/// `MEDIA_ENT_F_IO_V4L`: a DMA engine behind a video node.
pub const FUNCTION_IO_V4L: u32 = 0x0001_0001;
/// `MEDIA_ENT_F_CAM_SENSOR`.
pub const FUNCTION_CAM_SENSOR: u32 = 0x0002_0001;

/// `MEDIA_INTF_T_V4L_VIDEO` and `MEDIA_INTF_T_V4L_SUBDEV`.
pub const INTF_V4L_VIDEO: u32 = 0x200;
pub const INTF_V4L_SUBDEV: u32 = 0x203;

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Entity {
    pub id: u32,
    pub name: String,
    pub function: u32,
    pub flags: u32,
}

/// A device node (video, subdev) that gives user space a handle on an entity.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Interface {
    pub id: u32,
    pub kind: u32,
    pub major: u32,
    pub minor: u32,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Pad {
    pub id: u32,
    pub entity: u32,
    pub index: u32,
    pub flags: u32,
}

/// A data link joins a source pad to a sink pad; an interface link joins an interface to an
/// entity (`source` is then the interface id, `sink` the entity id).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Link {
    pub id: u32,
    pub source: u32,
    pub sink: u32,
    pub flags: u32,
}

impl Link {
    pub fn is_data(&self) -> bool {
        self.flags & LINK_TYPE_MASK == LINK_DATA
    }
    pub fn enabled(&self) -> bool {
        self.flags & LINK_ENABLED != 0
    }
    pub fn immutable(&self) -> bool {
        self.flags & LINK_IMMUTABLE != 0
    }
}

/// One media device's graph.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Topology {
    pub version: u64,
    pub entities: Vec<Entity>,
    pub interfaces: Vec<Interface>,
    pub pads: Vec<Pad>,
    pub links: Vec<Link>,
}

/// One link of the chain from the sensor to the video node, with the pads it joins.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Hop {
    pub link: Link,
    pub source: Pad,
    pub sink: Pad,
}

/// The chain from a sensor to a capture node: `hops[0]` leaves the sensor, the last hop
/// enters the video node's entity.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Path {
    pub sensor: Entity,
    pub video: Entity,
    pub hops: Vec<Hop>,
}

impl Topology {
    pub fn entity(&self, id: u32) -> Option<&Entity> {
        self.entities.iter().find(|e| e.id == id)
    }

    pub fn pad(&self, id: u32) -> Option<&Pad> {
        self.pads.iter().find(|p| p.id == id)
    }

    /// The entity a device node (by its char device number) is the interface of.
    pub fn entity_of_devnode(&self, major: u32, minor: u32) -> Option<&Entity> {
        let intf = self
            .interfaces
            .iter()
            .find(|i| i.major == major && i.minor == minor)?;
        let link = self
            .links
            .iter()
            .find(|l| l.flags & LINK_TYPE_MASK == LINK_INTERFACE && l.source == intf.id)?;
        self.entity(link.sink)
    }

    /// The device node (char device number) through which an entity is reached, if any.
    pub fn devnode_of_entity(&self, entity: u32) -> Option<(u32, u32)> {
        self.links
            .iter()
            .filter(|l| l.flags & LINK_TYPE_MASK == LINK_INTERFACE && l.sink == entity)
            .find_map(|l| self.interfaces.iter().find(|i| i.id == l.source))
            .map(|i| (i.major, i.minor))
    }

    fn sink_pads(&self, entity: u32) -> impl Iterator<Item = &Pad> {
        self.pads
            .iter()
            .filter(move |p| p.entity == entity && p.flags & PAD_SINK != 0)
    }

    /// Whether an entity is a sensor: its function says so, or it has no sink pad (nothing
    /// flows into it) and it is not itself a DMA engine.
    pub fn is_sensor(&self, e: &Entity) -> bool {
        e.function == FUNCTION_CAM_SENSOR
            || (e.function != FUNCTION_IO_V4L && self.sink_pads(e.id).next().is_none())
    }

    /// Walks upstream from the video node's entity to a sensor. Where a sink pad has several
    /// links, an enabled one is followed first, then the others in the driver's order; with
    /// `sensor` named, only a chain ending at that entity (by name, or a name starting with
    /// it) counts. The result names the links to enable; nothing is changed here.
    pub fn path_to_sensor(&self, video: u32, sensor: Option<&str>) -> Result<Path, String> {
        let start = self
            .entity(video)
            .ok_or_else(|| format!("entity {video} is not in the media graph"))?;
        let mut hops = Vec::new();
        let mut seen = vec![video];
        match self.walk(video, sensor, &mut hops, &mut seen) {
            Some(s) => {
                hops.reverse();
                Ok(Path {
                    sensor: s.clone(),
                    video: start.clone(),
                    hops,
                })
            }
            None => {
                let sensors: Vec<&str> = self
                    .entities
                    .iter()
                    .filter(|e| self.is_sensor(e))
                    .map(|e| e.name.as_str())
                    .collect();
                Err(match sensor {
                    Some(n) => format!(
                        "no chain of links leads from `{}` up to a sensor named `{n}`; the graph's sensors are {}",
                        start.name,
                        list(&sensors)
                    ),
                    None => format!(
                        "no chain of links leads from `{}` up to a sensor (the graph's sensors: {})",
                        start.name,
                        list(&sensors)
                    ),
                })
            }
        }
    }

    fn walk<'a>(
        &'a self,
        entity: u32,
        want: Option<&str>,
        hops: &mut Vec<Hop>,
        seen: &mut Vec<u32>,
    ) -> Option<&'a Entity> {
        let e = self.entity(entity)?;
        if seen.len() > 1 && self.is_sensor(e) {
            let named = want.is_none_or(|w| e.name == w || e.name.starts_with(w));
            return named.then_some(e);
        }
        for sink in self.sink_pads(entity) {
            let mut candidates: Vec<&Link> = self
                .links
                .iter()
                .filter(|l| l.is_data() && l.sink == sink.id)
                .collect();
            // Stable: enabled links first, then the driver's order.
            candidates.sort_by_key(|l| !l.enabled());
            for l in candidates {
                let Some(src) = self.pad(l.source) else {
                    continue;
                };
                if seen.contains(&src.entity) {
                    continue;
                }
                seen.push(src.entity);
                hops.push(Hop {
                    link: l.clone(),
                    source: src.clone(),
                    sink: sink.clone(),
                });
                if let Some(found) = self.walk(src.entity, want, hops, seen) {
                    return Some(found);
                }
                hops.pop();
                seen.pop();
            }
        }
        None
    }

    /// Enabled, changeable data links into `sink` other than `keep`: they must be disabled
    /// before `keep` is enabled (a sink pad takes one stream).
    pub fn rivals(&self, sink: u32, keep: u32) -> Vec<&Link> {
        self.links
            .iter()
            .filter(|l| l.is_data() && l.sink == sink && l.id != keep)
            .filter(|l| l.enabled() && !l.immutable())
            .collect()
    }
}

fn list(names: &[&str]) -> String {
    if names.is_empty() {
        "none".to_string()
    } else {
        names
            .iter()
            .map(|n| format!("`{n}`"))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// An entity's function in the kernel's words, for listings.
pub fn function_name(f: u32) -> &'static str {
    match f {
        0 => "unknown",
        FUNCTION_IO_V4L => "video node (DMA)",
        FUNCTION_CAM_SENSOR => "camera sensor",
        0x0002_0000 => "sub-device",
        0x0002_0002 => "flash",
        0x0002_0003 => "lens",
        0x4001 => "composer",
        0x4002 => "pixel formatter",
        0x4003 => "pixel encoding converter",
        0x4004 => "LUT",
        0x4005 => "scaler",
        0x4006 => "statistics",
        0x4007 => "encoder",
        0x4008 => "decoder",
        0x4009 => "ISP",
        0x5001 => "video mux",
        0x5002 => "video interface bridge (e.g. CSI-2 receiver)",
        _ => "other",
    }
}

/// What a media-bus code carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BusKind {
    Raw(SampleLayout, u8),
    /// Developed formats a sensor or bridge may send (RGB888, YUYV): the video node turns them
    /// into a V4L2 pixel format pinhole converts without the RAW stages.
    Developed,
    /// Named for listings only, never chosen: compressed Bayer (A-law, DPCM) and bus-specific
    /// serialisations of RGB.
    Other,
}

/// A media-bus format code (`MEDIA_BUS_FMT_*`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BusFormat {
    pub code: u32,
    pub name: &'static str,
    pub kind: BusKind,
}

use BayerPattern::{Bggr, Gbrg, Grbg, Rggb};

const fn cfa(p: BayerPattern, bits: u8) -> BusKind {
    BusKind::Raw(SampleLayout::Cfa(p), bits)
}
const fn mono(bits: u8) -> BusKind {
    BusKind::Raw(SampleLayout::Mono, bits)
}

/// The bus formats pinhole knows (linux/media-bus-format.h).
pub const BUS_FORMATS: &[BusFormat] = &[
    bus(0x3001, "SBGGR8_1X8", cfa(Bggr, 8)),
    bus(0x3013, "SGBRG8_1X8", cfa(Gbrg, 8)),
    bus(0x3002, "SGRBG8_1X8", cfa(Grbg, 8)),
    bus(0x3014, "SRGGB8_1X8", cfa(Rggb, 8)),
    bus(0x3007, "SBGGR10_1X10", cfa(Bggr, 10)),
    bus(0x300e, "SGBRG10_1X10", cfa(Gbrg, 10)),
    bus(0x300a, "SGRBG10_1X10", cfa(Grbg, 10)),
    bus(0x300f, "SRGGB10_1X10", cfa(Rggb, 10)),
    bus(0x3008, "SBGGR12_1X12", cfa(Bggr, 12)),
    bus(0x3010, "SGBRG12_1X12", cfa(Gbrg, 12)),
    bus(0x3011, "SGRBG12_1X12", cfa(Grbg, 12)),
    bus(0x3012, "SRGGB12_1X12", cfa(Rggb, 12)),
    bus(0x3019, "SBGGR14_1X14", cfa(Bggr, 14)),
    bus(0x301a, "SGBRG14_1X14", cfa(Gbrg, 14)),
    bus(0x301b, "SGRBG14_1X14", cfa(Grbg, 14)),
    bus(0x301c, "SRGGB14_1X14", cfa(Rggb, 14)),
    bus(0x301d, "SBGGR16_1X16", cfa(Bggr, 16)),
    bus(0x301e, "SGBRG16_1X16", cfa(Gbrg, 16)),
    bus(0x301f, "SGRBG16_1X16", cfa(Grbg, 16)),
    bus(0x3020, "SRGGB16_1X16", cfa(Rggb, 16)),
    bus(0x2001, "Y8_1X8", mono(8)),
    bus(0x200a, "Y10_1X10", mono(10)),
    bus(0x2013, "Y12_1X12", mono(12)),
    bus(0x202d, "Y14_1X14", mono(14)),
    bus(0x202e, "Y16_1X16", mono(16)),
    bus(0x100a, "RGB888_1X24", BusKind::Developed),
    bus(0x1013, "BGR888_1X24", BusKind::Developed),
    bus(0x100f, "RGB888_1X32_PADHI", BusKind::Developed),
    bus(0x1014, "GBR888_1X24", BusKind::Other),
    bus(0x101b, "BGR888_3X8", BusKind::Other),
    bus(0x101c, "RGB888_3X8", BusKind::Other),
    bus(0x100b, "RGB888_2X12_BE", BusKind::Other),
    bus(0x100c, "RGB888_2X12_LE", BusKind::Other),
    bus(0x1011, "RGB888_1X7X4_SPWG", BusKind::Other),
    bus(0x1012, "RGB888_1X7X4_JEIDA", BusKind::Other),
    bus(0x100d, "ARGB8888_1X32", BusKind::Other),
    bus(0x3015, "SBGGR10_ALAW8_1X8", BusKind::Other),
    bus(0x3016, "SGBRG10_ALAW8_1X8", BusKind::Other),
    bus(0x3017, "SGRBG10_ALAW8_1X8", BusKind::Other),
    bus(0x3018, "SRGGB10_ALAW8_1X8", BusKind::Other),
    bus(0x300b, "SBGGR10_DPCM8_1X8", BusKind::Other),
    bus(0x300c, "SGBRG10_DPCM8_1X8", BusKind::Other),
    bus(0x3009, "SGRBG10_DPCM8_1X8", BusKind::Other),
    bus(0x300d, "SRGGB10_DPCM8_1X8", BusKind::Other),
    bus(0x2006, "UYVY8_2X8", BusKind::Developed),
    bus(0x2008, "YUYV8_2X8", BusKind::Developed),
    bus(0x200f, "UYVY8_1X16", BusKind::Developed),
    bus(0x2011, "YUYV8_1X16", BusKind::Developed),
];

const fn bus(code: u32, name: &'static str, kind: BusKind) -> BusFormat {
    BusFormat { code, name, kind }
}

pub fn bus_format(code: u32) -> Option<&'static BusFormat> {
    BUS_FORMATS.iter().find(|b| b.code == code)
}

/// Whether two bus codes are both RAW or both developed: an entity whose source pad is in
/// the same family as its sink passes the stream through (a CSI-2 receiver sends on the
/// Bayer order and depth it receives, whatever its pad said before); one whose families
/// differ converts (a debayer) and keeps its own code. Unknown codes are no family.
pub fn same_family(a: u32, b: u32) -> bool {
    matches!(
        (bus_format(a).map(|f| f.kind), bus_format(b).map(|f| f.kind)),
        (Some(BusKind::Raw(..)), Some(BusKind::Raw(..)))
            | (Some(BusKind::Developed), Some(BusKind::Developed))
    )
}

/// A bus code by name, with or without `MEDIA_BUS_FMT_` (`SRGGB10_1X10`), for config and
/// messages.
pub fn bus_code(name: &str) -> Option<u32> {
    let n = name.trim().trim_start_matches("MEDIA_BUS_FMT_");
    BUS_FORMATS
        .iter()
        .find(|b| b.name.eq_ignore_ascii_case(n))
        .map(|b| b.code)
}

/// A bus code's name for listings (`SRGGB10_1X10`, or the number when unknown).
pub fn bus_name(code: u32) -> String {
    bus_format(code).map_or_else(|| format!("0x{code:04x}"), |b| b.name.to_string())
}

/// The V4L2 pixel formats a receiver may write a RAW bus format as: unpacked in 16-bit words
/// (or bytes at 8 bits) and MIPI-packed, in pinhole's order of preference. Used when the
/// driver does not filter `VIDIOC_ENUM_FMT` by bus code.
pub fn pixel_formats_for(code: u32) -> Vec<u32> {
    let Some(BusKind::Raw(layout, bits)) = bus_format(code).map(|b| b.kind) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for &(fourcc, l, packing, b) in crate::sources::fourcc::raw_formats() {
        if l == layout && b == bits {
            out.push((fourcc, packing));
        }
    }
    // Unpacked first: the ISP reads 16-bit words in place; packed rows are unpacked per tile.
    out.sort_by_key(|&(_, p)| !matches!(p, Packing::U8 | Packing::U16Le));
    out.into_iter().map(|(f, _)| f).collect()
}

/// The bus code a RAW pixel format is written from (the inverse of [`pixel_formats_for`]).
pub fn bus_code_for_pixel_format(fourcc: u32) -> Option<u32> {
    let &(_, layout, _, bits) = crate::sources::fourcc::raw_formats()
        .iter()
        .find(|(f, ..)| *f == fourcc)?;
    BUS_FORMATS
        .iter()
        .find(|b| b.kind == BusKind::Raw(layout, bits))
        .map(|b| b.code)
}

/// The frame rate from the sensor's blanking: pixels per second over pixels per frame
/// (active plus horizontal and vertical blanking).
pub fn fps_from_blanking(
    pixel_rate: i64,
    width: u32,
    height: u32,
    hblank: i64,
    vblank: i64,
) -> Option<f64> {
    let line = i64::from(width) + hblank;
    let frame = i64::from(height) + vblank;
    (pixel_rate > 0 && line > 0 && frame > 0)
        .then(|| pixel_rate as f64 / (line as f64 * frame as f64))
}

/// The vertical blanking that gives `fps`, clamped to the control's range and step.
pub fn vblank_for_fps(
    pixel_rate: i64,
    width: u32,
    height: u32,
    hblank: i64,
    fps: f64,
    range: (i64, i64, u64),
) -> Option<i64> {
    let line = i64::from(width) + hblank;
    if pixel_rate <= 0 || line <= 0 || !(fps.is_finite() && fps > 0.0) {
        return None;
    }
    let lines = (pixel_rate as f64 / (fps * line as f64)).round() as i64;
    let (min, max, step) = range;
    let step = (step.max(1)) as i64;
    let v = (lines - i64::from(height)).clamp(min, max);
    Some(min + (v - min) / step * step)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// vimc's default graph (kernel 6.1): two sensors, two debayers, a scaler, four capture
    /// nodes; Raw Capture 0 fed straight from Sensor A.
    fn vimc() -> Topology {
        let ent = |id, name: &str, function| Entity {
            id,
            name: name.to_string(),
            function,
            flags: 0,
        };
        let pad = |id, entity, index, flags| Pad {
            id,
            entity,
            index,
            flags,
        };
        let link = |id, source, sink, flags| Link {
            id,
            source,
            sink,
            flags,
        };
        Topology {
            version: 1,
            entities: vec![
                ent(1, "Sensor A", FUNCTION_CAM_SENSOR),
                ent(2, "Sensor B", FUNCTION_CAM_SENSOR),
                ent(3, "Debayer A", 0x4003),
                ent(4, "Debayer B", 0x4003),
                ent(5, "Raw Capture 0", FUNCTION_IO_V4L),
                ent(6, "Raw Capture 1", FUNCTION_IO_V4L),
                ent(7, "Scaler", 0x4005),
                ent(8, "RGB/YUV Capture", FUNCTION_IO_V4L),
            ],
            interfaces: vec![
                Interface {
                    id: 100,
                    kind: INTF_V4L_VIDEO,
                    major: 81,
                    minor: 0,
                },
                Interface {
                    id: 101,
                    kind: INTF_V4L_SUBDEV,
                    major: 81,
                    minor: 4,
                },
            ],
            pads: vec![
                pad(10, 1, 0, PAD_SOURCE),
                pad(11, 2, 0, PAD_SOURCE),
                pad(12, 3, 0, PAD_SINK),
                pad(13, 3, 1, PAD_SOURCE),
                pad(14, 4, 0, PAD_SINK),
                pad(15, 4, 1, PAD_SOURCE),
                pad(16, 5, 0, PAD_SINK),
                pad(17, 6, 0, PAD_SINK),
                pad(18, 7, 0, PAD_SINK),
                pad(19, 7, 1, PAD_SOURCE),
                pad(20, 8, 0, PAD_SINK),
            ],
            links: vec![
                link(30, 10, 12, LINK_ENABLED | LINK_IMMUTABLE),
                link(31, 10, 16, LINK_ENABLED | LINK_IMMUTABLE),
                link(32, 11, 14, LINK_ENABLED | LINK_IMMUTABLE),
                link(33, 11, 17, LINK_ENABLED | LINK_IMMUTABLE),
                link(34, 13, 18, LINK_ENABLED),
                link(35, 15, 18, 0),
                link(36, 19, 20, LINK_ENABLED | LINK_IMMUTABLE),
                link(40, 100, 5, LINK_INTERFACE | LINK_ENABLED),
                link(41, 101, 1, LINK_INTERFACE | LINK_ENABLED),
            ],
        }
    }

    #[test]
    fn the_raw_capture_node_leads_straight_to_its_sensor() {
        let t = vimc();
        let video = t.entity_of_devnode(81, 0).unwrap();
        assert_eq!(video.name, "Raw Capture 0");
        let p = t.path_to_sensor(video.id, None).unwrap();
        assert_eq!(p.sensor.name, "Sensor A");
        assert_eq!(p.hops.len(), 1);
        assert_eq!((p.hops[0].source.id, p.hops[0].sink.id), (10, 16));
        assert_eq!(t.devnode_of_entity(p.sensor.id), Some((81, 4)));
    }

    #[test]
    fn a_chain_through_a_scaler_follows_the_enabled_link_unless_a_sensor_is_named() {
        let t = vimc();
        let p = t.path_to_sensor(8, None).unwrap();
        assert_eq!(p.sensor.name, "Sensor A");
        let names: Vec<u32> = p.hops.iter().map(|h| h.link.id).collect();
        assert_eq!(names, vec![30, 34, 36], "sensor first, video node last");
        let p = t.path_to_sensor(8, Some("Sensor B")).unwrap();
        let names: Vec<u32> = p.hops.iter().map(|h| h.link.id).collect();
        assert_eq!(names, vec![32, 35, 36]);
        // Enabling 35 means disabling the enabled, mutable 34 into the same pad first.
        let rivals: Vec<u32> = t.rivals(18, 35).iter().map(|l| l.id).collect();
        assert_eq!(rivals, vec![34]);
        let e = t.path_to_sensor(5, Some("Sensor C")).unwrap_err();
        assert!(e.contains("`Sensor A`, `Sensor B`"), "{e}");
    }

    #[test]
    fn bus_codes_map_to_the_pixel_formats_a_receiver_writes() {
        let rg10 = crate::sources::fourcc::parse("RG10").unwrap();
        let praa = crate::sources::fourcc::parse("pRAA").unwrap();
        assert_eq!(pixel_formats_for(0x300f), vec![rg10, praa]);
        assert_eq!(bus_code_for_pixel_format(praa), Some(0x300f));
        assert_eq!(bus_code("MEDIA_BUS_FMT_SGRBG12_1X12"), Some(0x3011));
        assert_eq!(bus_name(0x3014), "SRGGB8_1X8");
        assert!(
            pixel_formats_for(0x100a).is_empty(),
            "RGB888 is no RAW format"
        );
        // A receiver left at 8-bit BGGR passes 10-bit RGGB on; a debayer (Bayer in, RGB888
        // out) keeps its own code.
        assert!(same_family(0x3001, 0x300f));
        assert!(!same_family(0x100a, 0x300f));
        assert!(!same_family(0x3015, 0x300f), "A-law Bayer is not read");
        assert_eq!(bus_name(0x100f), "RGB888_1X32_PADHI");
    }

    #[test]
    fn blanking_gives_the_frame_rate_and_back() {
        // IMX219 1640x1232 mode: 182.4 Mpx/s, line length 3448 (hblank 1808).
        let (rate, w, h, hb) = (182_400_000, 1640, 1232, 1808);
        let v = vblank_for_fps(rate, w, h, hb, 30.0, (4, 64_000, 1)).unwrap();
        let fps = fps_from_blanking(rate, w, h, hb, v).unwrap();
        assert!((fps - 30.0).abs() < 0.02, "{fps}");
        // Too fast for the mode: the smallest blanking, and the rate it really gives.
        let v = vblank_for_fps(rate, w, h, hb, 200.0, (4, 64_000, 1)).unwrap();
        assert_eq!(v, 4);
        assert!(fps_from_blanking(rate, w, h, hb, v).unwrap() < 43.0);
        assert_eq!(vblank_for_fps(0, w, h, hb, 30.0, (4, 10, 1)), None);
        assert_eq!(vblank_for_fps(rate, w, h, hb, f64::NAN, (4, 10, 1)), None);
        // The step is kept.
        let v = vblank_for_fps(rate, w, h, hb, 29.0, (4, 64_000, 8)).unwrap();
        assert_eq!((v - 4) % 8, 0);
    }
}
