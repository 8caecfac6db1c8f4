//! `pinhole cameras`: the cameras published on this machine; with `--devices`, the V4L2
//! capture nodes this machine has, with their stable ids, formats, sizes, rates and controls.

use pinhole::share::list_cameras;

#[derive(clap::Args)]
pub struct Args {
    /// List V4L2 capture devices (formats, sizes, frame rates, controls) instead.
    #[arg(long)]
    pub devices: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.devices {
        return devices();
    }
    let cameras = list_cameras()?;
    if cameras.is_empty() {
        println!("no cameras are published on this machine");
        return Ok(());
    }
    println!(
        "{:<20} {:<24} {:>7} {:>10} {:>8} {:>8} {:>5} {:>6}",
        "CAMERA", "STATE", "FPS", "FRAMES", "DROPPED", "DRIVER", "SUBS", "LAYOUT"
    );
    for c in cameras {
        // The daemon's own view when it publishes one; else only what iceoryx2 knows.
        let status = pinhole::share::read_status(&c.camera).ok().flatten();
        match status {
            Some(s) if c.publishers > 0 => {
                println!(
                    "{:<20} {:<24} {:>7.1} {:>10} {:>8} {:>8} {:>5} {:>6}",
                    c.camera,
                    s.state,
                    s.fps,
                    s.frames_published,
                    s.frames_dropped,
                    s.driver_dropped,
                    c.subscribers,
                    c.layout_version
                );
                if !s.reason.is_empty() {
                    println!("{:<20} ({})", "", s.reason);
                }
            }
            _ => {
                let state = if c.publishers > 0 { "live" } else { "gone" };
                println!(
                    "{:<20} {:<24} {:>7} {:>10} {:>8} {:>8} {:>5} {:>6}",
                    c.camera, state, "-", "-", "-", "-", c.subscribers, c.layout_version
                );
            }
        }
    }
    Ok(())
}

#[cfg(not(feature = "v4l2"))]
fn devices() -> anyhow::Result<()> {
    anyhow::bail!(
        "this pinhole was built without V4L2 support: rebuild with `--features v4l2` \
         (needs libclang: apt-get install libclang-dev)"
    )
}

#[cfg(feature = "v4l2")]
fn devices() -> anyhow::Result<()> {
    use pinhole::sources::fourcc;
    use pinhole::sources::v4l2::device;
    use pinhole::sources::v4l2::ioctl::{FrameIntervals, FrameSizes};

    let nodes = device::list();
    if nodes.is_empty() {
        println!(
            "no V4L2 capture devices (is the driver loaded, and are you in the `video` group?)"
        );
        return Ok(());
    }
    let rate = |(n, d): (u32, u32)| {
        if n == 0 {
            "?".to_string()
        } else {
            let f = f64::from(d) / f64::from(n);
            format!("{}", (f * 100.0).round() / 100.0)
        }
    };
    for info in nodes {
        let node = match device::open(&info.path) {
            Ok(n) => n,
            Err(e) => {
                println!("{}: {e}", info.path.display());
                continue;
            }
        };
        let offer = match device::offer(&node) {
            Ok(o) => o,
            Err(e) => {
                println!("{}: {e}", info.path.display());
                continue;
            }
        };
        println!("{}", info.path.display());
        println!("  id:      {}", info.id);
        println!("  driver:  {}", info.caps.driver);
        println!("  card:    {}", info.caps.card);
        println!("  bus:     {}", info.caps.bus_info);
        println!(
            "  planes:  {}",
            if info.caps.multiplanar() {
                "multi-planar"
            } else {
                "single-planar"
            }
        );
        if let Some(c) = &offer.current {
            println!(
                "  current: {} {}x{}{}",
                fourcc::name(c.fourcc).trim_end(),
                c.width,
                c.height,
                offer
                    .interval
                    .map_or(String::new(), |i| format!(" at {} fps", rate(i)))
            );
        }
        println!("  formats:");
        for (f, sizes, rates) in &offer.formats {
            let known = if fourcc::classify(f.fourcc).is_some() {
                ""
            } else {
                " (not read by pinhole)"
            };
            println!(
                "    {:<4}  {}{known}",
                fourcc::name(f.fourcc).trim_end(),
                f.description
            );
            match sizes {
                FrameSizes::Discrete(v) => {
                    for (w, h) in v {
                        let r = rates.iter().find(|((rw, rh), _)| (rw, rh) == (w, h));
                        let r = match r.map(|x| &x.1) {
                            Some(FrameIntervals::Discrete(iv)) => {
                                iv.iter().map(|&i| rate(i)).collect::<Vec<_>>().join(", ") + " fps"
                            }
                            Some(FrameIntervals::Stepwise { min, max }) => {
                                format!("{}-{} fps", rate(*max), rate(*min))
                            }
                            None => String::new(),
                        };
                        println!("          {w}x{h}  {r}");
                    }
                }
                FrameSizes::Stepwise { width, height } => println!(
                    "          {}x{} to {}x{} (steps {}x{})",
                    width.0, height.0, width.1, height.1, width.2, height.2
                ),
            }
        }
        println!("  controls:");
        if offer.controls.is_empty() {
            println!("    (none on the node itself)");
        }
        for (c, v) in &offer.controls {
            print_control(c, *v, None);
        }
        match &offer.media {
            None => {}
            Some(Err(e)) => println!("  media pipeline: cannot be read: {e}"),
            Some(Ok(m)) => print_media(m),
        }
    }
    Ok(())
}

#[cfg(feature = "v4l2")]
fn print_control(
    c: &pinhole::sources::v4l2::ioctl::ControlDesc,
    v: Option<i64>,
    on: Option<&std::path::Path>,
) {
    use pinhole::sources::v4l2::device;
    let mut line = format!(
        "    {:<36} {:<8} {}..={} step {} default {}",
        device::control_key(&c.name),
        c.kind.name(),
        c.minimum,
        c.maximum,
        c.step,
        c.default
    );
    if let Some(v) = v {
        line += &format!(" value {v}");
    }
    if c.read_only() {
        line += " (read-only)";
    }
    if c.inactive() {
        line += " (inactive)";
    }
    if pinhole::sources::v4l2::modifies_layout(c) {
        line += " (changes the Bayer order)";
    }
    if let Some(p) = on {
        line += &format!(" [{}]", p.display());
    }
    println!("{line}");
    if !c.menu.is_empty() {
        let items: Vec<String> = c.menu.iter().map(|(i, l)| format!("{i}: {l}")).collect();
        println!("      {}", items.join(", "));
    }
}

#[cfg(feature = "v4l2")]
fn print_media(m: &pinhole::sources::v4l2::pipeline::MediaReport) {
    use pinhole::sources::mc;
    use pinhole::sources::v4l2::pipeline::describe_sizes;
    println!(
        "  media pipeline: {} ({}, {}, {})",
        m.media_path.display(),
        m.info.driver,
        m.info.model,
        m.info.bus_info
    );
    println!("    chain:   {}", m.chain.join(" -> "));
    println!("    sensor:  {}", m.sensor);
    println!("    sensor formats:");
    for o in &m.sensor_offer {
        println!(
            "      {:<18} {}",
            mc::bus_name(o.code),
            describe_sizes(&o.sizes)
        );
    }
    println!("    entities:");
    for e in &m.entities {
        println!(
            "      {:<24} {}{}",
            e.entity.name,
            mc::function_name(e.entity.function),
            e.node
                .as_ref()
                .map_or(String::new(), |p| format!(", {}", p.display()))
        );
        for (index, flags, fmt) in &e.pads {
            let dir = if flags & mc::PAD_SINK != 0 {
                "sink"
            } else {
                "source"
            };
            let f = fmt.map_or(String::new(), |f| {
                format!(" {} {}x{}", mc::bus_name(f.code), f.width, f.height)
            });
            println!("        pad {index} ({dir}){f}");
        }
    }
    println!("    links:");
    for (s, sp, k, kp, flags) in &m.links {
        let mut state = vec![if flags & mc::LINK_ENABLED != 0 {
            "enabled"
        } else {
            "disabled"
        }];
        if flags & mc::LINK_IMMUTABLE != 0 {
            state.push("immutable");
        }
        println!("      \"{s}\":{sp} -> \"{k}\":{kp} [{}]", state.join(", "));
    }
    println!("    sensor controls:");
    for (path, c, v) in &m.controls {
        print_control(c, *v, Some(path));
    }
}
