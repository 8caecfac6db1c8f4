//! Auto exposure against a simulated raw sensor: scene radiance x exposure time x gain, clipped
//! at white, with a control delay (requests take effect frames later), optional noise from a
//! seeded generator, and optional rounding of exposure to lines and gain to steps.

use pinhole::frame::{BayerPattern, RawFrame, RawMeta, SampleLayout};
use pinhole::isp::exposure::ExposureStats;
use pinhole::sources::auto_exposure::{AeConfig, AutoExposure, Settings};

const W: usize = 96;
const H: usize = 64;
const BLACK: f32 = 256.0;
const WHITE: f32 = 4095.0;
const FRAME_S: f32 = 1.0 / 30.0;

/// splitmix64: a small seeded generator, so noisy runs repeat exactly.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f32 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Roughly standard normal (the sum of four uniforms, rescaled).
    fn normal(&mut self) -> f32 {
        ((0..4).map(|_| self.next()).sum::<f32>() - 2.0) * 3f32.sqrt()
    }
}

struct Sensor {
    /// Normalised level per unit of total exposure (seconds x gain), per site.
    radiance: Vec<f32>,
    /// Scene brightness multiplier (for step changes).
    scale: f32,
    delay: u64,
    frame: u64,
    in_force: Settings,
    queue: Vec<(u64, Settings)>,
    rng: Option<Rng>,
    /// Exposure rounded to whole lines of this length, gain to steps of 1/16.
    line_s: Option<f32>,
}

impl Sensor {
    /// A scene whose unclipped mean level is `mean_per_total` x exposure x gain: a gradient
    /// with a few patches, under a Bayer filter that passes less red and blue than green.
    fn new(mean_per_total: f32, delay: u64, start: Settings) -> Self {
        let mut radiance = vec![0f32; W * H];
        for y in 0..H {
            for x in 0..W {
                let mut v = 0.2 + 1.6 * x as f32 / W as f32;
                if (x / 16 + y / 16) % 3 == 0 {
                    v *= 0.4;
                }
                let site = [0.55, 1.0, 1.0, 0.7][(y & 1) * 2 + (x & 1)];
                radiance[y * W + x] = v * site;
            }
        }
        let mean = radiance.iter().sum::<f32>() / radiance.len() as f32;
        radiance
            .iter_mut()
            .for_each(|r| *r *= mean_per_total / mean);
        Self {
            radiance,
            scale: 1.0,
            delay,
            frame: 0,
            in_force: start,
            queue: Vec::new(),
            rng: None,
            line_s: None,
        }
    }

    fn noisy(mut self, seed: u64) -> Self {
        self.rng = Some(Rng(seed));
        self
    }

    /// Adds bright lights: `fraction` of the sites at `level` per unit exposure.
    fn with_lights(mut self, fraction: f32, level: f32) -> Self {
        let n = (fraction * self.radiance.len() as f32) as usize;
        for r in &mut self.radiance[..n] {
            *r = level;
        }
        self
    }

    fn quantised(mut self, line_s: f32) -> Self {
        self.line_s = Some(line_s);
        self
    }

    /// The next frame and the settings it was captured with.
    fn capture(&mut self) -> (RawFrame, Settings) {
        let f = self.frame;
        let due = self.queue.iter().filter(|(at, _)| *at <= f).count();
        if let Some(&(_, s)) = self.queue[..due].last() {
            self.in_force = s;
        }
        self.queue.drain(..due);
        self.frame += 1;
        let e = self.in_force.total() * self.scale;
        let mut meta = RawMeta::new("sim", 12);
        meta.black_level = [BLACK; 4];
        meta.white_level = [WHITE; 4];
        let data = self
            .radiance
            .iter()
            .map(|&r| {
                let mut v = r * e;
                if let Some(rng) = &mut self.rng {
                    // Read noise of 0.2% of white and shot noise of a 10k-electron well.
                    let sigma = (4e-6 + v.clamp(0.0, 1.0) * 1e-4).sqrt();
                    v += sigma * rng.normal();
                }
                (BLACK + v * (WHITE - BLACK)).round().clamp(0.0, WHITE) as u16
            })
            .collect();
        let frame = RawFrame {
            width: W,
            height: H,
            layout: SampleLayout::Cfa(BayerPattern::Rggb),
            data,
            meta,
        };
        (frame, self.in_force)
    }

    /// A request written after the last captured frame; first in force `delay` frames later.
    fn write(&mut self, mut s: Settings) {
        if let Some(line) = self.line_s {
            s.exposure_s = ((s.exposure_s / line).round().max(1.0)) * line;
            s.gain = (s.gain * 16.0).round() / 16.0;
        }
        self.queue.push((self.frame - 1 + self.delay, s));
    }
}

fn config(delay: u32) -> AeConfig {
    let mut c = AeConfig::new([1e-4, 0.1], [1.0, 16.0]);
    c.frame_interval_s = Some(FRAME_S);
    c.control_delay_frames = delay;
    c
}

#[derive(Default)]
struct Run {
    /// Mean level of each frame.
    means: Vec<f32>,
    /// Settings in force for each frame.
    settings: Vec<Settings>,
    /// (frame, request) for each request.
    requests: Vec<(usize, Settings)>,
    clipped: Vec<f32>,
}

impl Run {
    /// First frame from which every mean stays within the tolerance of the target.
    fn converged_at(&self, cfg: &AeConfig) -> Option<usize> {
        let tol = cfg.tolerance_ev * std::f32::consts::LN_2;
        let out = |m: &f32| (m / cfg.target).ln().abs() > tol;
        match self.means.iter().rposition(out) {
            None => Some(0),
            Some(i) if i + 1 < self.means.len() => Some(i + 1),
            Some(_) => None,
        }
    }

    /// Reversals of the direction of successive requests from frame `from` on.
    fn direction_changes(&self, from: usize) -> usize {
        let totals: Vec<f32> = self
            .requests
            .iter()
            .filter(|(f, _)| *f >= from)
            .map(|(_, s)| s.total())
            .collect();
        let signs: Vec<bool> = totals.windows(2).map(|w| w[1] > w[0]).collect();
        signs.windows(2).filter(|w| w[0] != w[1]).count()
    }
}

fn run(
    ae: &mut AutoExposure,
    sensor: &mut Sensor,
    frames: usize,
    report: bool,
    mut before: impl FnMut(usize, &mut Sensor),
) -> Run {
    let mut r = Run::default();
    for i in 0..frames {
        before(i, sensor);
        let (frame, in_force) = sensor.capture();
        let stats = ExposureStats::measure(&frame.image()).unwrap();
        r.means.push(stats.mean);
        r.clipped.push(stats.clipped);
        r.settings.push(in_force);
        if let Some(req) = ae.update(&stats, report.then_some(in_force)) {
            r.requests.push((i, req));
            sensor.write(req);
        }
    }
    r
}

fn assert_in_ranges(cfg: &AeConfig, r: &Run) {
    for (i, s) in &r.requests {
        assert!(
            s.exposure_s >= cfg.exposure_s[0] && s.exposure_s <= cfg.max_exposure_s(),
            "frame {i}: {s:?}"
        );
        assert!(
            s.exposure_s <= FRAME_S,
            "frame {i}: longer than a frame: {s:?}"
        );
        assert!(
            s.gain >= cfg.gain[0] && s.gain <= cfg.gain[1],
            "frame {i}: {s:?}"
        );
        // Exposure before gain: gain above its minimum only at the longest exposure.
        assert!(
            s.gain <= cfg.gain[0] || s.exposure_s >= cfg.max_exposure_s(),
            "frame {i}: gain before exposure: {s:?}"
        );
    }
}

fn report(name: &str, r: &Run, cfg: &AeConfig) {
    let peak = r.means.iter().fold(0f32, |a, &m| a.max(m)) / cfg.target;
    println!(
        "{name}: converged at frame {:?}, {} requests, final mean {:.4}, peak/target {:.3}",
        r.converged_at(cfg),
        r.requests.len(),
        r.means.last().unwrap(),
        peak
    );
}

const DARK_START: Settings = Settings {
    exposure_s: 1e-4,
    gain: 1.0,
};
const BRIGHT_START: Settings = Settings {
    exposure_s: FRAME_S,
    gain: 16.0,
};

#[test]
fn converges_from_dark_without_overshoot() {
    for (delay, report_values) in [(2, true), (2, false), (3, true), (3, false)] {
        let cfg = config(delay);
        let mut ae = AutoExposure::new(cfg, DARK_START).unwrap();
        // Needs 20 ms at unity gain: about 7.6 stops above the start.
        let mut s = Sensor::new(cfg.target / 0.02, delay as u64, DARK_START).noisy(7);
        let r = run(&mut ae, &mut s, 90, report_values, |_, _| {});
        report(
            &format!("dark, delay {delay}, report {report_values}"),
            &r,
            &cfg,
        );
        let at = r.converged_at(&cfg).expect("converges");
        assert!(
            at <= 12 * delay as usize,
            "delay {delay}: converged at {at}"
        );
        let peak = r.means.iter().fold(0f32, |a, &m| a.max(m));
        assert!(peak <= cfg.target * 1.03, "overshoot: peak {peak}");
        assert_eq!(r.direction_changes(0), 0);
        assert!(r.requests.iter().all(|(f, _)| *f < at + 2 * delay as usize));
        assert_in_ranges(&cfg, &r);
        // Every frame is at least as bright as the last, give or take noise.
        assert!(r.means.windows(2).all(|w| w[1] >= w[0] * 0.98));
    }
}

#[test]
fn converges_from_bright_without_undershoot() {
    for (delay, report_values) in [(2, true), (3, false)] {
        let cfg = config(delay);
        let mut ae = AutoExposure::new(cfg, BRIGHT_START).unwrap();
        // Needs 2 ms at unity gain: the start is 8 stops over, the frame all white.
        let mut s = Sensor::new(cfg.target / 0.002, delay as u64, BRIGHT_START).noisy(11);
        let r = run(&mut ae, &mut s, 90, report_values, |_, _| {});
        report(
            &format!("bright, delay {delay}, report {report_values}"),
            &r,
            &cfg,
        );
        assert!(r.clipped[0] > 0.99, "{}", r.clipped[0]);
        let at = r.converged_at(&cfg).expect("converges");
        assert!(at <= 8 * delay as usize, "delay {delay}: converged at {at}");
        let low = r.means.iter().fold(1f32, |a, &m| a.min(m));
        assert!(low >= cfg.target * 0.97, "undershoot: low {low}");
        assert_eq!(r.direction_changes(0), 0);
        assert_in_ranges(&cfg, &r);
        // Gain went first: the first request keeps the longest exposure while gain drops.
        let first = r.requests[0].1;
        assert!(first.gain < BRIGHT_START.gain);
    }
}

#[test]
fn gain_only_after_exposure_is_at_its_limit() {
    let cfg = config(2);
    let mut ae = AutoExposure::new(cfg, DARK_START).unwrap();
    // Needs E = 0.2 s: the whole 1/30 s frame and gain 6.
    let mut s = Sensor::new(cfg.target / 0.2, 2, DARK_START).noisy(3);
    let r = run(&mut ae, &mut s, 60, true, |_, _| {});
    report("needs gain", &r, &cfg);
    assert!(r.converged_at(&cfg).is_some());
    assert_in_ranges(&cfg, &r);
    let last = r.settings.last().unwrap();
    assert!((last.exposure_s - FRAME_S).abs() < 1e-7, "{last:?}");
    assert!(last.gain > 5.0 && last.gain < 7.0, "{last:?}");
    // Then the scene brightens 16x: gain comes down to 1 before exposure shortens.
    let mut r2 = run(&mut ae, &mut s, 60, true, |i, s| {
        if i == 0 {
            s.scale = 16.0
        }
    });
    report("needs gain, then 16x brighter", &r2, &cfg);
    assert_in_ranges(&cfg, &r2);
    let settings = std::mem::take(&mut r2.settings);
    let first_short = settings
        .iter()
        .position(|s| s.exposure_s < FRAME_S * 0.999)
        .expect("exposure shortened");
    assert!(settings[..first_short]
        .windows(2)
        .all(|w| w[1].gain <= w[0].gain));
    assert!(settings[first_short..].iter().all(|s| s.gain == 1.0));
}

#[test]
fn follows_steps_of_scene_brightness() {
    let cfg = config(2);
    let mut ae = AutoExposure::new(cfg, DARK_START).unwrap();
    let mut s = Sensor::new(cfg.target / 0.01, 2, DARK_START).noisy(5);
    let r = run(&mut ae, &mut s, 200, true, |i, s| match i {
        60 => s.scale = 8.0,
        120 => s.scale = 1.0 / 16.0,
        _ => {}
    });
    let cfg_tol = cfg.tolerance_ev * std::f32::consts::LN_2;
    for (from, to) in [(0usize, 60usize), (60, 120), (120, 200)] {
        let part = Run {
            means: r.means[from..to].to_vec(),
            requests: r
                .requests
                .iter()
                .filter(|(f, _)| (from..to).contains(f))
                .copied()
                .collect(),
            ..Run::default()
        };
        let at = part.converged_at(&cfg).expect("reconverges");
        println!("step at {from}: converged {at} frames later");
        assert!(at <= 24, "step at {from}: took {at} frames");
        assert_eq!(part.direction_changes(0), 0, "step at {from}");
        assert!(
            (part.means.last().unwrap() / cfg.target).ln().abs() <= cfg_tol,
            "step at {from}"
        );
    }
    // The brighter step clipped most of the frame; it was still taken without undershoot.
    assert!(r.clipped[60] > 0.5, "{}", r.clipped[60]);
    assert!(r.means[60..120].iter().all(|&m| m >= cfg.target * 0.97));
}

#[test]
fn stays_put_once_converged_in_noise() {
    let cfg = config(2);
    let mut ae = AutoExposure::new(cfg, DARK_START).unwrap();
    let mut s = Sensor::new(cfg.target / 0.015, 2, DARK_START)
        .noisy(99)
        .quantised(30e-6);
    let r = run(&mut ae, &mut s, 300, true, |_, _| {});
    report("noise and rounded controls", &r, &cfg);
    let at = r.converged_at(&cfg).expect("converges");
    assert!(at <= 30);
    assert_eq!(r.direction_changes(0), 0);
    let late = r.requests.iter().filter(|(f, _)| *f > at + 4).count();
    assert_eq!(late, 0, "requests after convergence: {:?}", r.requests);
}

#[test]
fn a_few_bright_lights_do_not_make_it_hunt() {
    // 3% of the frame is a light far above white at any useful exposure: the mean reads the
    // rest, the lights stay clipped, and the loop settles rather than chasing them.
    let cfg = config(2);
    let mut ae = AutoExposure::new(cfg, BRIGHT_START).unwrap();
    let mut s = Sensor::new(cfg.target / 0.01, 2, BRIGHT_START)
        .with_lights(0.03, 2000.0)
        .noisy(1);
    let r = run(&mut ae, &mut s, 120, true, |_, _| {});
    report("lights", &r, &cfg);
    let at = r.converged_at(&cfg).expect("converges");
    assert!(at <= 24, "{at}");
    assert_eq!(r.direction_changes(0), 0);
    assert!(r.clipped.last().unwrap() > &0.02);
}

#[test]
fn a_saturated_scene_darkens_to_the_limits() {
    let cfg = config(2);
    let start = Settings {
        exposure_s: 0.01,
        gain: 2.0,
    };
    let mut ae = AutoExposure::new(cfg, start).unwrap();
    // Too bright even at 0.1 ms and unity gain.
    let mut s = Sensor::new(cfg.target / 1e-6, 2, start);
    let r = run(&mut ae, &mut s, 40, true, |_, _| {});
    report("saturated", &r, &cfg);
    let totals: Vec<f32> = r.requests.iter().map(|(_, s)| s.total()).collect();
    assert!(totals.windows(2).all(|w| w[1] < w[0]));
    assert_eq!(
        r.settings.last().unwrap(),
        &Settings {
            exposure_s: 1e-4,
            gain: 1.0
        }
    );
    let last = r.requests.last().unwrap().0;
    assert!(last < 12, "at the limit after frame {last}");
}

#[test]
fn a_black_scene_ramps_to_the_limits_and_stays() {
    for report_values in [true, false] {
        let cfg = config(2);
        let mut ae = AutoExposure::new(cfg, DARK_START).unwrap();
        let mut s = Sensor::new(0.0, 2, DARK_START).noisy(4);
        let r = run(&mut ae, &mut s, 60, report_values, |_, _| {});
        report("black", &r, &cfg);
        let totals: Vec<f32> = r.requests.iter().map(|(_, s)| s.total()).collect();
        assert!(totals.windows(2).all(|w| w[1] > w[0]));
        // Bounded steps: at most 3 stops each.
        let mut prev = DARK_START.total();
        for t in &totals {
            assert!(t / prev <= 8.0 * 1.0001, "{prev} -> {t}");
            prev = *t;
        }
        assert_eq!(
            r.settings.last().unwrap(),
            &Settings {
                exposure_s: FRAME_S,
                gain: 16.0
            }
        );
        let last = r.requests.last().unwrap().0;
        println!("black: at the limits after frame {last}");
        assert!(last < 20);
        assert_in_ranges(&cfg, &r);
    }
}

#[test]
fn fixed_settings_never_request() {
    let fixed = Settings {
        exposure_s: 0.005,
        gain: 2.0,
    };
    let mut cfg = AeConfig::fixed(fixed);
    cfg.frame_interval_s = Some(FRAME_S);
    let mut ae = AutoExposure::new(cfg, DARK_START).unwrap();
    assert_eq!(ae.start(), fixed);
    for scene in [0.0, 1.0, 1e6] {
        let mut s = Sensor::new(scene, 2, fixed).noisy(2);
        let r = run(&mut ae, &mut s, 20, true, |_, _| {});
        assert!(r.requests.is_empty());
    }
}

#[test]
fn fixed_exposure_time_leaves_gain_to_follow() {
    let mut cfg = config(2);
    cfg.exposure_s = [0.01, 0.01];
    let mut ae = AutoExposure::new(cfg, DARK_START).unwrap();
    assert_eq!(ae.start().exposure_s, 0.01);
    let mut s = Sensor::new(cfg.target / 0.04, 2, ae.start());
    let r = run(&mut ae, &mut s, 60, true, |_, _| {});
    assert!(r.converged_at(&cfg).is_some());
    assert!(r.requests.iter().all(|(_, s)| s.exposure_s == 0.01));
    assert!((r.settings.last().unwrap().gain - 4.0).abs() < 0.5);
}

#[test]
fn bad_configs_are_refused() {
    let mut c = config(2);
    c.gain = [4.0, 2.0];
    let e = AutoExposure::new(c, DARK_START).unwrap_err().to_string();
    assert!(e.contains("auto_exposure.gain"), "{e}");
}
