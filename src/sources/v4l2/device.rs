//! Finding and opening capture nodes: the list `pinhole cameras --devices` prints, the stable
//! id a camera is found again by after a replug (`/dev/videoN` numbers are handed out in
//! order of appearance and change), and format negotiation.

use std::io;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use v4l::device::Handle;

use super::ioctl::{self, Caps, ControlDesc, FormatDesc, FrameIntervals, FrameSizes, PixFormat};
use crate::error::{Error, Result};
use crate::frame::{RawMeta, YcbcrEncoding};
use crate::sources::buffer::StreamFormat;
use crate::sources::fourcc::{self, PixelKind};

/// A capture node and who it is.
#[derive(Clone, Debug)]
pub struct NodeInfo {
    pub path: PathBuf,
    pub caps: Caps,
    /// The kernel's name of the video device (`/sys/class/video4linux/videoN/name`): tells
    /// apart several nodes of one bus device (an ISP's main and self paths).
    pub node_name: String,
    /// `bus_info/node_name`: the same camera on the same port keeps it across replugs.
    pub id: String,
}

/// An open node: the `v4l` crate's handle (it closes the fd) and what QUERYCAP said.
pub struct Node {
    pub handle: Arc<Handle>,
    pub info: NodeInfo,
}

fn node_name(path: &Path) -> Option<String> {
    let n = path.file_name()?.to_str()?;
    std::fs::read_to_string(format!("/sys/class/video4linux/{n}/name"))
        .ok()
        .map(|s| s.trim().to_string())
}

/// `/dev/video*`, in numeric order.
fn video_nodes() -> Vec<PathBuf> {
    dev_nodes("video")
}

/// `/dev/<prefix>N` nodes, in numeric order.
pub fn dev_nodes(prefix: &str) -> Vec<PathBuf> {
    let mut nodes: Vec<(u32, PathBuf)> = std::fs::read_dir("/dev")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let n = name.strip_prefix(prefix)?.parse::<u32>().ok()?;
            Some((n, e.path()))
        })
        .collect();
    nodes.sort();
    nodes.into_iter().map(|(_, p)| p).collect()
}

/// Opens a node read-write, non-blocking (DQBUF then never waits: poll does).
pub fn open(path: &Path) -> io::Result<Node> {
    let dev = v4l::Device::with_path(path)?;
    let handle = dev.handle();
    let caps = ioctl::querycap(handle.fd())?;
    let name = node_name(path).unwrap_or_else(|| caps.card.clone());
    let id = format!("{}/{}", caps.bus_info, name);
    Ok(Node {
        handle,
        info: NodeInfo {
            path: path.to_owned(),
            caps,
            node_name: name,
            id,
        },
    })
}

/// Every video capture node that can stream.
pub fn list() -> Vec<NodeInfo> {
    video_nodes()
        .iter()
        .filter_map(|p| open(p).ok())
        .map(|n| n.info)
        .filter(|i| i.caps.is_capture() && i.caps.streaming())
        .collect()
}

/// The node with stable id `id`, if it is there now.
pub fn find_by_id(id: &str) -> Option<Node> {
    video_nodes()
        .iter()
        .filter_map(|p| open(p).ok())
        .find(|n| n.info.id == id && n.info.caps.is_capture())
}

/// Frame rates offered at one frame size.
pub type SizeRates = ((u32, u32), FrameIntervals);

/// What one node offers, for `pinhole cameras --devices`.
pub struct NodeOffer {
    pub info: NodeInfo,
    pub formats: Vec<(FormatDesc, FrameSizes, Vec<SizeRates>)>,
    pub controls: Vec<(ControlDesc, Option<i64>)>,
    pub current: Option<PixFormat>,
    pub interval: Option<(u32, u32)>,
    /// The media-controller pipeline behind the node (sensor, links, pad formats), or why it
    /// could not be read.
    pub media: Option<std::result::Result<super::pipeline::MediaReport, String>>,
}

/// Formats (with sizes, and rates for up to 8 sizes of each), controls with their values.
pub fn offer(node: &Node) -> io::Result<NodeOffer> {
    let fd = node.handle.fd();
    let t = node.info.caps.buf_type();
    let mut formats = Vec::new();
    for f in ioctl::enum_formats(fd, t)? {
        let sizes = ioctl::enum_frame_sizes(fd, f.fourcc).unwrap_or(FrameSizes::Discrete(vec![]));
        let probe: Vec<(u32, u32)> = match &sizes {
            FrameSizes::Discrete(v) => v.iter().copied().take(8).collect(),
            FrameSizes::Stepwise { width, height } => vec![(width.1, height.1)],
        };
        let rates = probe
            .into_iter()
            .filter_map(|(w, h)| {
                ioctl::enum_frame_intervals(fd, f.fourcc, w, h)
                    .ok()
                    .map(|i| ((w, h), i))
            })
            .collect();
        formats.push((f, sizes, rates));
    }
    let media = super::pipeline::MediaPipeline::discover(fd, node.info.caps.caps, None)
        .map(|p| p.map(|p| p.report()))
        .map_err(|e| e.to_string())
        .transpose();
    let own = match ioctl::query_controls(fd) {
        Ok(c) => c,
        // Media-controller nodes have no controls of their own: the sensor has them.
        Err(e) if e.raw_os_error() == Some(libc::ENOTTY) => Vec::new(),
        Err(e) => return Err(e),
    };
    let controls = own
        .into_iter()
        .map(|c| {
            let v = (c.kind.settable() && !c.disabled())
                .then(|| ioctl::get_control(fd, c.id, c.kind).ok())
                .flatten();
            (c, v)
        })
        .collect();
    Ok(NodeOffer {
        current: ioctl::get_format(fd, t).ok(),
        interval: ioctl::get_frame_interval(fd, t).ok().flatten(),
        info: node.info.clone(),
        formats,
        controls,
        media,
    })
}

/// A control's name as the config writes it: lower case, runs of anything else as one `_`
/// ("Exposure Time, Absolute" is `exposure_time_absolute`).
pub fn control_key(name: &str) -> String {
    let mut out = String::with_capacity(name.len());
    for c in name.chars() {
        if c.is_ascii_alphanumeric() {
            out.push(c.to_ascii_lowercase());
        } else if !out.ends_with('_') && !out.is_empty() {
            out.push('_');
        }
    }
    while out.ends_with('_') {
        out.pop();
    }
    out
}

/// What the stream will deliver, from the format the driver settled on.
pub fn stream_format(f: &PixFormat, camera: &str, black_level: f32) -> Result<StreamFormat> {
    let kind = fourcc::classify(f.fourcc).ok_or_else(|| unsupported(f.fourcc))?;
    let (w, h) = (f.width as usize, f.height as usize);
    let stride0 = f.planes.first().map_or(0, |p| p.0 as usize);
    Ok(match kind {
        PixelKind::Raw {
            layout,
            packing,
            bits,
        } => {
            let mut meta = RawMeta::new(camera, bits);
            meta.black_level = [black_level; 4];
            StreamFormat::Raw {
                width: w,
                height: h,
                layout,
                packing,
                stride: if stride0 == 0 {
                    packing.row_bytes(w)
                } else {
                    stride0
                },
                meta,
            }
        }
        PixelKind::Video(format) => {
            let separate = fourcc::separate_chroma_plane(f.fourcc);
            let stride1 = if separate {
                f.planes.get(1).map_or(stride0, |p| p.0 as usize)
            } else {
                stride0
            };
            StreamFormat::Video {
                format,
                width: w,
                height: h,
                strides: [stride0, stride1],
                chroma_offset: (format == crate::frame::VideoFormat::Nv12 && !separate)
                    .then_some(stride0 * h),
                encoding: ycbcr_encoding(f),
            }
        }
    })
}

/// V4L2's colorimetry fields to the matrix and range to decode with. Defaults follow the
/// V4L2 rules: the encoding defaults from the colorspace (Rec. 709 for REC709/HD, else 601),
/// the range is limited for Y'CbCr unless a JPEG colorspace or full range is given.
fn ycbcr_encoding(f: &PixFormat) -> YcbcrEncoding {
    const COLORSPACE_REC709: u32 = 3;
    const COLORSPACE_JPEG: u32 = 7;
    const YCBCR_ENC_601: u32 = 1;
    const YCBCR_ENC_709: u32 = 2;
    const QUANTIZATION_FULL_RANGE: u32 = 1;
    let bt709 = match f.ycbcr_enc {
        YCBCR_ENC_709 => true,
        YCBCR_ENC_601 => false,
        _ => f.colorspace == COLORSPACE_REC709,
    };
    let full = f.quantization == QUANTIZATION_FULL_RANGE || f.colorspace == COLORSPACE_JPEG;
    match (bt709, full) {
        (false, false) => YcbcrEncoding::Bt601Limited,
        (false, true) => YcbcrEncoding::Bt601Full,
        (true, false) => YcbcrEncoding::Bt709Limited,
        (true, true) => YcbcrEncoding::Bt709Full,
    }
}

pub fn unsupported(code: u32) -> Error {
    Error::Invalid(format!(
        "pixel format `{}` is not one pinhole reads; it reads {}",
        fourcc::name(code).trim_end(),
        fourcc::supported().join(", ")
    ))
}

/// Picks the format to ask for: the config's, else the node's best by `fourcc::preference`.
pub fn choose_format(offered: &[FormatDesc], wanted: Option<u32>) -> Result<u32> {
    if let Some(w) = wanted {
        if fourcc::classify(w).is_none() {
            return Err(unsupported(w));
        }
        if !offered.iter().any(|f| f.fourcc == w) {
            return Err(Error::Invalid(format!(
                "the camera does not offer `{}`; it offers {}",
                fourcc::name(w).trim_end(),
                offered
                    .iter()
                    .map(|f| fourcc::name(f.fourcc).trim_end().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
        return Ok(w);
    }
    offered
        .iter()
        .filter_map(|f| fourcc::preference(f.fourcc).map(|p| (p, f.fourcc)))
        .max()
        .map(|(_, c)| c)
        .ok_or_else(|| {
            Error::Invalid(format!(
                "the camera offers no format pinhole reads ({}); it reads {}",
                offered
                    .iter()
                    .map(|f| fourcc::name(f.fourcc).trim_end().to_string())
                    .collect::<Vec<_>>()
                    .join(", "),
                fourcc::supported().join(", ")
            ))
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_keys() {
        assert_eq!(
            control_key("Exposure Time, Absolute"),
            "exposure_time_absolute"
        );
        assert_eq!(control_key("Gain"), "gain");
        assert_eq!(control_key("Test Pattern"), "test_pattern");
        assert_eq!(control_key("  Horizontal Flip "), "horizontal_flip");
        assert_eq!(
            control_key("Percentage of Dropped Buffers"),
            "percentage_of_dropped_buffers"
        );
    }
}
