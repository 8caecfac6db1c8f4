//! Per-stage timing and queue depth, recorded without allocating: a fixed ring of the latest
//! durations gives the median, running sums give the mean.

use std::time::Duration;

const RING: usize = 1024;

/// Timing of one stage.
#[derive(Clone)]
pub struct StageStats {
    pub name: &'static str,
    ring: Box<[f32; RING]>,
    count: u64,
    total_ms: f64,
    max_ms: f32,
    depth_sum: u64,
    depth_max: usize,
}

impl StageStats {
    pub fn new(name: &'static str) -> Self {
        Self {
            name,
            ring: Box::new([0.0; RING]),
            count: 0,
            total_ms: 0.0,
            max_ms: 0.0,
            depth_sum: 0,
            depth_max: 0,
        }
    }

    /// One frame took `d`; `queue_depth` frames were waiting at its input when it started.
    pub fn record(&mut self, d: Duration, queue_depth: usize) {
        let ms = d.as_secs_f32() * 1e3;
        self.ring[(self.count % RING as u64) as usize] = ms;
        self.count += 1;
        self.total_ms += f64::from(ms);
        self.max_ms = self.max_ms.max(ms);
        self.depth_sum += queue_depth as u64;
        self.depth_max = self.depth_max.max(queue_depth);
    }

    pub fn frames(&self) -> u64 {
        self.count
    }

    pub fn mean_ms(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            self.total_ms / self.count as f64
        }
    }

    pub fn max_ms(&self) -> f64 {
        f64::from(self.max_ms)
    }

    /// Median over the latest (up to 1024) frames. Sorts a copy: call it for reports, not per frame.
    pub fn median_ms(&self) -> f64 {
        let n = (self.count as usize).min(RING);
        if n == 0 {
            return 0.0;
        }
        let mut v: Vec<f32> = self.ring[..n].to_vec();
        v.sort_by(f32::total_cmp);
        let m = if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        };
        f64::from(m)
    }

    pub fn mean_queue_depth(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            self.depth_sum as f64 / self.count as f64
        }
    }

    pub fn max_queue_depth(&self) -> usize {
        self.depth_max
    }

    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "stage": self.name,
            "frames": self.count,
            "median_ms": round3(self.median_ms()),
            "mean_ms": round3(self.mean_ms()),
            "max_ms": round3(self.max_ms()),
            "mean_queue_depth": round3(self.mean_queue_depth()),
            "max_queue_depth": self.depth_max,
        })
    }
}

pub(crate) fn round3(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_and_mean() {
        let mut s = StageStats::new("x");
        for ms in [1u64, 5, 3] {
            s.record(Duration::from_millis(ms), 1);
        }
        assert!((s.median_ms() - 3.0).abs() < 1e-3);
        assert!((s.mean_ms() - 3.0).abs() < 1e-3);
        assert_eq!(s.max_queue_depth(), 1);
    }
}
