//! Temporal smoothing of white-balance gains for live video. The estimators in
//! `white_balance` judge each frame alone, so their gains jitter from frame to frame (noise,
//! moving objects) and a developed stream would flicker in colour. [`GainSmoother`] low-passes
//! the R/G and B/G gains with a first-order filter in the log domain: a gain of 2 and one of 1/2
//! are equally far from 1, and the filter moves by the same ratio whichever way the colour
//! changes. A step in the input is followed monotonically without overshoot (each update moves
//! a fixed fraction of the remaining distance); a constant input is reached exactly.
//!
//! An optional dead band holds the output while the input stays within a small ratio of it, so
//! an estimator's sub-percent wobble never reaches the picture; once the input leaves the band,
//! the filter follows it until it has caught up.

use crate::error::{Error, Result};

/// Log-domain distance below which the output snaps onto the input (about 1e-4 %).
const SNAP: f32 = 1e-6;

/// Smooths successive R, G, B white-balance gains; outputs have G = 1.
#[derive(Clone, Debug, PartialEq)]
pub struct GainSmoother {
    time_constant_frames: f32,
    /// ln(1 + dead band ratio).
    dead_band: f32,
    /// ln(R/G), ln(B/G) of the output; `None` until the first frame.
    state: Option<[f32; 2]>,
    /// Following the input after it left the dead band.
    moving: bool,
}

impl GainSmoother {
    /// A filter with a time constant in frames (0: no smoothing) and a dead band as a ratio
    /// (0.02: inputs within 2% of the output leave it where it is; 0: no dead band). For a time
    /// constant in seconds, divide by the frame interval, or pass elapsed frames to
    /// [`GainSmoother::update_after`].
    pub fn new(time_constant_frames: f32, dead_band: f32) -> Result<Self> {
        if !(time_constant_frames.is_finite() && time_constant_frames >= 0.0) {
            return Err(Error::config(
                "isp.white_balance.time_constant_frames",
                format!("{time_constant_frames} must be a number of frames, 0 or more"),
            ));
        }
        if !(dead_band.is_finite() && (0.0..0.5).contains(&dead_band)) {
            return Err(Error::config(
                "isp.white_balance.dead_band",
                format!("{dead_band} must be a ratio in 0..0.5 (0.02 is 2%)"),
            ));
        }
        Ok(Self {
            time_constant_frames,
            dead_band: dead_band.ln_1p(),
            state: None,
            moving: false,
        })
    }

    /// Forgets the history: the next input passes through (a new scene, a restarted stream).
    pub fn reset(&mut self) {
        self.state = None;
        self.moving = false;
    }

    /// The current output, if any frame has been seen.
    pub fn current(&self) -> Option<[f32; 3]> {
        self.state.map(gains_of)
    }

    /// One frame's gains in, smoothed gains out.
    pub fn update(&mut self, gains: [f32; 3]) -> [f32; 3] {
        self.update_after(gains, 1.0)
    }

    /// Gains of a frame `frames` after the previous one (more than 1 when frames were dropped
    /// or not estimated; a fraction for a time constant in other units). Gains that are not
    /// positive numbers are ignored: the output stays (or is unity before any valid input).
    pub fn update_after(&mut self, gains: [f32; 3], frames: f32) -> [f32; 3] {
        let ok = |v: f32| v.is_finite() && v > 0.0;
        if !gains.iter().all(|&g| ok(g)) {
            return self.current().unwrap_or([1.0; 3]);
        }
        let input = [(gains[0] / gains[1]).ln(), (gains[2] / gains[1]).ln()];
        let Some(state) = &mut self.state else {
            self.state = Some(input);
            return gains_of(input);
        };
        let distance = (input[0] - state[0]).abs().max((input[1] - state[1]).abs());
        if !self.moving && distance <= self.dead_band {
            return gains_of(*state);
        }
        self.moving = true;
        if distance <= SNAP {
            *state = input;
            self.moving = false;
            return gains_of(*state);
        }
        let frames = if frames.is_finite() {
            frames.max(0.0)
        } else {
            1.0
        };
        let alpha = if self.time_constant_frames == 0.0 {
            1.0
        } else {
            1.0 - (-frames / self.time_constant_frames).exp()
        };
        for (s, i) in state.iter_mut().zip(input) {
            *s += alpha * (i - *s);
        }
        gains_of(*state)
    }
}

fn gains_of(s: [f32; 2]) -> [f32; 3] {
    [s[0].exp(), 1.0, s[1].exp()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_frame_passes_through() {
        let mut f = GainSmoother::new(8.0, 0.0).unwrap();
        assert_eq!(f.current(), None);
        let g = f.update([2.0, 1.0, 1.5]);
        assert!((g[0] - 2.0).abs() < 1e-6 && g[1] == 1.0 && (g[2] - 1.5).abs() < 1e-6);
        // Inputs are normalised to green.
        f.reset();
        let g = f.update([4.0, 2.0, 3.0]);
        assert!((g[0] - 2.0).abs() < 1e-6 && (g[2] - 1.5).abs() < 1e-6);
    }

    #[test]
    fn constant_input_converges_exactly() {
        for band in [0.0, 0.03] {
            let mut f = GainSmoother::new(6.0, band).unwrap();
            f.update([1.2, 1.0, 2.4]);
            let target = [1.9, 1.0, 1.7];
            let mut last = [0.0; 3];
            for _ in 0..300 {
                last = f.update(target);
            }
            let exact = GainSmoother::new(0.0, 0.0).unwrap().update(target);
            assert_eq!(last, exact, "dead band {band}");
        }
    }

    #[test]
    fn steps_are_followed_monotonically_without_overshoot() {
        let mut f = GainSmoother::new(5.0, 0.0).unwrap();
        f.update([1.5, 1.0, 2.0]);
        let (mut prev_r, mut prev_b) = (1.5f32, 2.0f32);
        let mut reached = None;
        for i in 0..100 {
            let g = f.update([3.0, 1.0, 1.0]);
            assert!(g[0] >= prev_r && g[0] <= 3.0, "frame {i}: {g:?}");
            assert!(g[2] <= prev_b && g[2] >= 1.0, "frame {i}: {g:?}");
            (prev_r, prev_b) = (g[0], g[2]);
            if reached.is_none() && (g[0] / 3.0).ln().abs() < 0.01 {
                reached = Some(i);
            }
        }
        // 1% of a 2x step (ln 2 / 0.01 = 69): tau * ln(69) = 21 frames.
        let reached = reached.unwrap();
        assert!((19..=23).contains(&reached), "{reached}");
        // The first move is 1 - exp(-1/5) = 18% of the way, in the log domain.
        let mut f = GainSmoother::new(5.0, 0.0).unwrap();
        f.update([1.0; 3]);
        let g = f.update([2.0, 1.0, 0.5]);
        let want = (1.0 - (-0.2f32).exp()) * 2f32.ln();
        assert!((g[0].ln() - want).abs() < 1e-5 && (g[2].ln() + want).abs() < 1e-5);
    }

    #[test]
    fn frame_to_frame_noise_is_damped() {
        // An estimator that jitters by up to +-10% every frame around fixed gains.
        let mut f = GainSmoother::new(8.0, 0.0).unwrap();
        let mut seed = 12345u64;
        let mut jitter = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            1.0 + 0.1 * (((seed >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0)
        };
        let mut prev: Option<[f32; 3]> = None;
        let (mut worst_step, mut worst_off) = (0f32, 0f32);
        for i in 0..400 {
            let g = f.update([2.0 * jitter(), 1.0, 1.5 * jitter()]);
            if i >= 40 {
                let p = prev.unwrap();
                worst_step = worst_step
                    .max((g[0] / p[0]).ln().abs())
                    .max((g[2] / p[2]).ln().abs());
                worst_off = worst_off
                    .max((g[0] / 2.0).ln().abs())
                    .max((g[2] / 1.5).ln().abs());
            }
            prev = Some(g);
        }
        // The input moves up to 20% between frames; the output under 2.5% (1 - e^(-1/8) of
        // the worst distance), and wanders less than 5% from the truth.
        assert!(worst_step < 0.025, "frame to frame {worst_step}");
        assert!(worst_off < 0.05, "from the truth {worst_off}");
    }

    #[test]
    fn dead_band_holds_small_wobble_and_follows_large_moves() {
        let mut f = GainSmoother::new(4.0, 0.02).unwrap();
        let start = f.update([2.0, 1.0, 1.5]);
        for k in 0..50 {
            let w = if k % 2 == 0 { 1.015 } else { 0.99 };
            assert_eq!(f.update([2.0 * w, 1.0, 1.5 / w]), start);
        }
        let g = f.update([2.2, 1.0, 1.5]);
        assert!(g[0] > start[0] && g[0] < 2.2);
        // Once moving it catches up fully, even inside the band.
        let mut last = g;
        for _ in 0..200 {
            last = f.update([2.2, 1.0, 1.5]);
        }
        assert_eq!(last[0], 2.2f32.ln().exp());
    }

    #[test]
    fn dropped_frames_and_bad_input() {
        let mut a = GainSmoother::new(4.0, 0.0).unwrap();
        let mut b = a.clone();
        a.update([1.0; 3]);
        b.update([1.0; 3]);
        a.update([2.0, 1.0, 1.0]);
        let two = a.update([2.0, 1.0, 1.0]);
        let once = b.update_after([2.0, 1.0, 1.0], 2.0);
        assert!((two[0] - once[0]).abs() < 1e-5);
        assert_eq!(b.update([f32::NAN, 1.0, 1.0]), once);
        assert_eq!(b.update([1.0, 0.0, 1.0]), once);
        assert!(GainSmoother::new(-1.0, 0.0).is_err());
        assert!(GainSmoother::new(1.0, f32::NAN).is_err());
        let mut fresh = GainSmoother::new(1.0, 0.0).unwrap();
        assert_eq!(fresh.update([0.0, 1.0, 1.0]), [1.0; 3]);
    }
}
