//! Auto exposure for raw sensors: a damped loop from [`ExposureStats`] to exposure time and
//! analogue gain, in physical units (seconds, gain multiplier). The V4L2 source turns its
//! requests into controls; this module knows nothing of devices.
//!
//! **Metering.** The loop drives the frame's mean linear level (after black, 1 = white) to
//! [`AeConfig::target`], by default 0.125: three stops below saturation, which is where ISO
//! 12232's saturation-based speed puts an 18% grey (at 1/7.8 = 12.8% of saturation). A scene
//! that averages like a grey card then keeps its diffuse whites at about 0.7 of saturation,
//! half a stop of headroom for speculars and colour channels that run ahead of green.
//!
//! **Policy.** Total exposure E = exposure time x gain. Each update moves ln E towards
//! ln(E * target / mean) by a fraction `1 - exp(-d / tau)` (d the control delay in frames, the
//! loop's period while it is moving; tau the configured time constant), at most
//! [`MAX_STEP_EV`] per update. E is then split with exposure time first: time up to its maximum
//! (the control's maximum, never longer than the frame interval), then gain; darkening
//! therefore takes gain away before time, so noise is never bought while a longer exposure is
//! available. A dead band with hysteresis stops hunting: the loop starts when the error
//! exceeds `tolerance_ev` and, once moving, continues until it is within half of that.
//!
//! **Clipping.** A clipped frame's mean under-reads the scene. When at least [`HEAVY_CLIP`] of
//! the frame is clipped and the loop darkens, it takes the whole measured error in one update
//! instead of a damped fraction. That is the largest step that cannot overshoot: the clipped
//! mean is concave in E, so after darkening by target/mean the mean is still at or above
//! target. A black frame (mean near or below 0) brightens by the bounded maximum step.
//!
//! **Control delay.** A request returned for frame n is first in force for frame
//! n + `control_delay_frames`. Frames in between still show the old settings and are ignored.
//! When the caller knows the settings in force for each frame (the frame header carries them),
//! the loop waits until they have moved towards the request (nearer to it than to what was
//! before, which tolerates a driver rounding exposure to lines and gain to its steps), or gives
//! up after [`REPORT_SLACK_FRAMES`] frames more than the delay and trusts the report. When it
//! does not know (`in_force` is `None`), it waits exactly the delay and assumes its request.
//! An underestimated delay makes the loop act on stale frames and overshoot; an overestimated
//! one only slows it.
//!
//! **Off.** Degenerate ranges fix a control: a fixed exposure time with a gain range lets only
//! gain follow the scene, and with both fixed ([`AeConfig::fixed`]) the loop never requests
//! anything (the caller writes [`AutoExposure::start`] once).

use crate::error::{Error, Result};
use crate::isp::exposure::{ExposureStats, CLIPPED};

/// Exposure time and analogue gain.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Settings {
    /// Exposure (integration) time in seconds.
    pub exposure_s: f32,
    /// Analogue gain as a multiplier (1 = the sensor's unity gain).
    pub gain: f32,
}

impl Settings {
    /// Total exposure, seconds x gain.
    pub fn total(&self) -> f32 {
        self.exposure_s * self.gain
    }
}

/// Largest change of total exposure per update, in stops (x8): a black frame from a covered
/// lens or a flash in front of it cannot swing the exposure across its whole range at once,
/// while indoor-to-daylight (some 7-10 stops) still takes only three or four updates.
pub const MAX_STEP_EV: f32 = 3.0;
/// Fraction of clipped grid points from which darkening takes the whole measured error.
pub const HEAVY_CLIP: f32 = 0.05;
/// Frames beyond the control delay that the loop waits for reported settings to show its
/// request before it trusts the report as it is.
pub const REPORT_SLACK_FRAMES: u32 = 3;
/// Mean level below which a frame counts as black (about half a 12-bit step).
const MEAN_FLOOR: f32 = 1e-4;
/// Requests that differ from the settings in force by less than this (relative) are not made.
const SAME_REQUEST: f32 = 0.01;

/// How auto exposure behaves, in physical units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AeConfig {
    /// Mean normalised linear level to reach (after black; 1 = white), in (0, 0.98).
    pub target: f32,
    /// Exposure time range in seconds, `[min, max]`: the control's limits, or narrower (a
    /// shorter max limits motion blur). Equal ends fix the exposure time.
    pub exposure_s: [f32; 2],
    /// Frame interval in seconds, when known: exposure time never exceeds it.
    pub frame_interval_s: Option<f32>,
    /// Analogue gain range, `[min, max]`. Equal ends fix the gain.
    pub gain: [f32; 2],
    /// Time constant of the damping, in frames: each update corrects `1 - exp(-delay / tau)`
    /// of the error in ln E. 0 corrects it all at once.
    pub time_constant_frames: f32,
    /// Frames from writing a request to the first frame captured with it (at least 1).
    pub control_delay_frames: u32,
    /// Dead band in stops (EV): errors smaller than this start no correction.
    pub tolerance_ev: f32,
}

impl AeConfig {
    /// Defaults for everything but the ranges: target 0.125, time constant 4 frames, control
    /// delay 2 frames (common for sensor exposure registers), dead band 1/6 stop (about 12%,
    /// around the smallest brightness step worth a visible change in video).
    pub fn new(exposure_s: [f32; 2], gain: [f32; 2]) -> Self {
        Self {
            target: 0.125,
            exposure_s,
            frame_interval_s: None,
            gain,
            time_constant_frames: 4.0,
            control_delay_frames: 2,
            tolerance_ev: 1.0 / 6.0,
        }
    }

    /// Auto exposure off: these settings and no others.
    pub fn fixed(settings: Settings) -> Self {
        Self::new(
            [settings.exposure_s, settings.exposure_s],
            [settings.gain, settings.gain],
        )
    }

    /// True when neither exposure nor gain may change.
    pub fn is_fixed(&self) -> bool {
        self.exposure_s[0] >= self.max_exposure_s() && self.gain[0] >= self.gain[1]
    }

    /// The longest exposure time allowed: the range's maximum, capped by the frame interval.
    pub fn max_exposure_s(&self) -> f32 {
        let max = self.exposure_s[1];
        self.frame_interval_s.map_or(max, |t| max.min(t))
    }

    /// Refuses a config the loop cannot follow, naming the key and what to do.
    pub fn validate(&self) -> Result<()> {
        let err = |key: &str, msg: String| Err(Error::config(format!("auto_exposure.{key}"), msg));
        let positive = |v: f32| v.is_finite() && v > 0.0;
        if !(positive(self.target) && self.target < CLIPPED) {
            return err(
                "target",
                format!(
                    "{} is not a mean level in (0, {CLIPPED}) (linear, after black; 1 is white; \
                     0.125 is three stops below saturation)",
                    self.target
                ),
            );
        }
        let [emin, emax] = self.exposure_s;
        if !(positive(emin) && positive(emax) && emin <= emax) {
            return err(
                "exposure_s",
                format!(
                    "[{emin}, {emax}] is not a range of positive seconds with min <= max \
                     (check the sensor's exposure control limits)"
                ),
            );
        }
        if let Some(t) = self.frame_interval_s {
            if !positive(t) {
                return err(
                    "frame_interval_s",
                    format!("{t} is not a positive number of seconds"),
                );
            }
            if t < emin {
                return err(
                    "exposure_s",
                    format!(
                        "the shortest exposure {emin} s is longer than the frame interval {t} s; \
                         lower the frame rate or the exposure minimum"
                    ),
                );
            }
        }
        let [gmin, gmax] = self.gain;
        if !(positive(gmin) && positive(gmax) && gmin <= gmax) {
            return err(
                "gain",
                format!("[{gmin}, {gmax}] is not a range of positive gains with min <= max"),
            );
        }
        if !(self.time_constant_frames.is_finite() && self.time_constant_frames >= 0.0) {
            return err(
                "time_constant_frames",
                format!(
                    "{} must be a number of frames, 0 or more",
                    self.time_constant_frames
                ),
            );
        }
        if !(1..=16).contains(&self.control_delay_frames) {
            return err(
                "control_delay_frames",
                format!(
                    "{} must be in 1..=16 (a request cannot change a frame already captured)",
                    self.control_delay_frames
                ),
            );
        }
        if !(positive(self.tolerance_ev) && self.tolerance_ev <= 2.0) {
            return err(
                "tolerance_ev",
                format!("{} must be in (0, 2] stops", self.tolerance_ev),
            );
        }
        Ok(())
    }

    /// Exposure time first, then gain, for a total exposure `total` (seconds x gain), clamped
    /// into the ranges.
    pub fn split(&self, total: f32) -> Settings {
        let [gmin, gmax] = self.gain;
        let exposure_s = (total / gmin).clamp(self.exposure_s[0], self.max_exposure_s());
        let gain = (total / exposure_s).clamp(gmin, gmax);
        Settings { exposure_s, gain }
    }
}

/// A request waiting to take effect.
#[derive(Clone, Copy, Debug)]
struct Pending {
    request: Settings,
    before: Settings,
    frames: u32,
}

impl Pending {
    /// Each control the request changes has moved nearer to the request than to its old value.
    fn shown_by(&self, now: Settings) -> bool {
        let moved = |req: f32, before: f32, now: f32| {
            (req / before).ln().abs() < 1e-4 || (now / req).ln().abs() < (now / before).ln().abs()
        };
        moved(
            self.request.exposure_s,
            self.before.exposure_s,
            now.exposure_s,
        ) && moved(self.request.gain, self.before.gain, now.gain)
    }
}

/// The auto-exposure loop for one stream.
#[derive(Clone, Debug)]
pub struct AutoExposure {
    config: AeConfig,
    /// Fraction of the ln E error corrected per update.
    speed: f32,
    /// What the loop believes is in force when the caller cannot tell.
    assumed: Settings,
    pending: Option<Pending>,
    /// Inside the dead band's outer edge but still moving (hysteresis).
    moving: bool,
}

impl AutoExposure {
    /// A loop for a sensor whose controls are now at `current`.
    pub fn new(config: AeConfig, current: Settings) -> Result<Self> {
        config.validate()?;
        let tau = config.time_constant_frames;
        let speed = if tau == 0.0 {
            1.0
        } else {
            1.0 - (-(config.control_delay_frames as f32) / tau).exp()
        };
        let mut ae = Self {
            config,
            speed,
            assumed: current,
            pending: None,
            moving: false,
        };
        ae.reset(current);
        Ok(ae)
    }

    pub fn config(&self) -> &AeConfig {
        &self.config
    }

    /// The settings to write before streaming: `current` clamped into the ranges (for a fixed
    /// config, the fixed settings).
    pub fn start(&self) -> Settings {
        self.assumed
    }

    /// Forgets any request in flight (a restarted stream); `current` is what the controls hold.
    pub fn reset(&mut self, current: Settings) {
        let ok = |v: f32| v.is_finite() && v > 0.0;
        let total = if ok(current.exposure_s) && ok(current.gain) {
            current.total()
        } else {
            self.config.exposure_s[0] * self.config.gain[0]
        };
        self.assumed = self.config.split(total);
        self.pending = None;
        self.moving = false;
    }

    /// One frame: its statistics and the settings in force for it (`None` when the driver does
    /// not say). Returns the settings to write, or `None` when the frame is within tolerance,
    /// a request is still on its way, the loop is at its limits, or the config is fixed.
    pub fn update(
        &mut self,
        stats: &ExposureStats,
        in_force: Option<Settings>,
    ) -> Option<Settings> {
        if self.config.is_fixed() {
            return None;
        }
        if let Some(p) = &mut self.pending {
            p.frames += 1;
            let delay = self.config.control_delay_frames;
            let arrived = match in_force {
                Some(now) => p.shown_by(now) || p.frames >= delay + REPORT_SLACK_FRAMES,
                None => p.frames >= delay,
            };
            if !arrived {
                return None;
            }
            self.pending = None;
        }
        let ok = |v: f32| v.is_finite() && v > 0.0;
        let now = match in_force {
            Some(s) if ok(s.exposure_s) && ok(s.gain) => s,
            _ => self.assumed,
        };
        if stats.samples == 0 || !stats.mean.is_finite() {
            return None;
        }

        let error = (self.config.target / stats.mean.max(MEAN_FLOOR)).ln();
        let tolerance = self.config.tolerance_ev * std::f32::consts::LN_2;
        let band = if self.moving {
            0.5 * tolerance
        } else {
            tolerance
        };
        if error.abs() <= band {
            self.moving = false;
            return None;
        }
        self.moving = true;
        let heavy_clip = error < 0.0 && stats.clipped >= HEAVY_CLIP;
        let step = if heavy_clip {
            error
        } else {
            self.speed * error
        };
        let max_step = MAX_STEP_EV * std::f32::consts::LN_2;
        let request = self
            .config
            .split(now.total() * step.clamp(-max_step, max_step).exp());
        let same = |a: f32, b: f32| (a / b).ln().abs() < SAME_REQUEST;
        if same(request.exposure_s, now.exposure_s) && same(request.gain, now.gain) {
            return None;
        }
        self.assumed = request;
        self.pending = Some(Pending {
            request,
            before: now,
            frames: 0,
        });
        Some(request)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> AeConfig {
        let mut c = AeConfig::new([1e-4, 0.1], [1.0, 16.0]);
        c.frame_interval_s = Some(1.0 / 30.0);
        c
    }

    #[test]
    fn split_prefers_exposure_time() {
        let c = config();
        let s = c.split(0.01);
        assert_eq!(
            s,
            Settings {
                exposure_s: 0.01,
                gain: 1.0
            }
        );
        let s = c.split(0.1);
        assert!((s.exposure_s - 1.0 / 30.0).abs() < 1e-7 && (s.gain - 3.0).abs() < 1e-5);
        assert_eq!(c.split(100.0).gain, 16.0);
        assert_eq!(
            c.split(1e-9),
            Settings {
                exposure_s: 1e-4,
                gain: 1.0
            }
        );
    }

    #[test]
    fn validation_names_the_key() {
        let bad = |f: fn(&mut AeConfig)| {
            let mut c = config();
            f(&mut c);
            c.validate().unwrap_err().to_string()
        };
        assert!(bad(|c| c.target = 1.0).contains("auto_exposure.target"));
        assert!(bad(|c| c.target = f32::NAN).contains("auto_exposure.target"));
        assert!(bad(|c| c.exposure_s = [0.1, 0.01]).contains("auto_exposure.exposure_s"));
        assert!(bad(|c| c.exposure_s = [0.0, 0.01]).contains("auto_exposure.exposure_s"));
        assert!(bad(|c| c.frame_interval_s = Some(1e-5)).contains("frame interval"));
        assert!(bad(|c| c.gain = [0.0, 2.0]).contains("auto_exposure.gain"));
        assert!(bad(|c| c.time_constant_frames = -1.0).contains("time_constant_frames"));
        assert!(bad(|c| c.control_delay_frames = 0).contains("control_delay_frames"));
        assert!(bad(|c| c.tolerance_ev = 0.0).contains("tolerance_ev"));
        assert!(config().validate().is_ok());
        assert!(AeConfig::fixed(Settings {
            exposure_s: 0.01,
            gain: 2.0
        })
        .is_fixed());
        assert!(!config().is_fixed());
    }

    #[test]
    fn waits_for_reported_settings_or_the_delay() {
        let stats = |mean: f32| ExposureStats {
            samples: 1,
            mean,
            histogram: [0; 64],
            clipped: 0.0,
        };
        let start = Settings {
            exposure_s: 0.001,
            gain: 1.0,
        };
        let mut ae = AutoExposure::new(config(), start).unwrap();
        let req = ae.update(&stats(0.01), Some(start)).unwrap();
        assert!(req.exposure_s > start.exposure_s);
        // The report still shows the old settings: wait, up to delay + slack frames.
        for _ in 0..config().control_delay_frames + REPORT_SLACK_FRAMES - 1 {
            assert_eq!(ae.update(&stats(0.01), Some(start)), None);
        }
        assert!(
            ae.update(&stats(0.01), Some(start)).is_some(),
            "gave up waiting"
        );
        // Rounded by the driver but nearer the request: taken as arrived at once.
        let mut ae = AutoExposure::new(config(), start).unwrap();
        let req = ae.update(&stats(0.01), Some(start)).unwrap();
        let rounded = Settings {
            exposure_s: req.exposure_s * 0.97,
            gain: req.gain,
        };
        assert!(ae.update(&stats(0.01), Some(rounded)).is_some());
        // No reports: exactly the delay.
        let mut ae = AutoExposure::new(config(), start).unwrap();
        assert!(ae.update(&stats(0.01), None).is_some());
        assert_eq!(ae.update(&stats(0.01), None), None);
        assert!(ae.update(&stats(0.01), None).is_some());
    }
}
