//! Frame numbers that only go up.
//!
//! `v4l2_buffer.sequence` is a `u32` that starts again at 0 on every STREAMON, wraps after
//! 2^32 frames, and on some drivers repeats a number or steps back: vivid does both when its
//! capture thread runs late in a loaded VM. pinhole's sequence is what the graph, the recorder
//! and subscribers count lost frames by, so it has to rise by one per delivered frame plus the
//! frames the driver skipped, across reconnects and whatever the driver does. A frame whose
//! driver number does not move forward is still a new frame (a new buffer was filled): it gets
//! the next number and counts as no drop.

/// What the driver's numbering did that a well-behaved one does not.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Quirk {
    /// The same driver sequence twice in a row.
    Repeated { driver: u32 },
    /// The driver's sequence went back without a new stream.
    Backwards { from: u32, to: u32 },
}

/// One delivered frame's place in the sequence.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Step {
    /// pinhole's sequence number of the frame.
    pub global: u64,
    /// Frames the driver skipped just before this one (its sequence jumped).
    pub driver_dropped: u64,
    /// Every frame lost before this one: the driver's skips, or the frames a lost camera would
    /// have sent while it was away.
    pub missed: u64,
    pub quirk: Option<Quirk>,
}

#[derive(Debug, Default)]
pub(crate) struct SequenceCounter {
    /// The previous frame of the current stream: (driver sequence, pinhole's sequence).
    prev: Option<(u32, u64)>,
    last: Option<u64>,
}

impl SequenceCounter {
    /// A new stream (STREAMON after a reconnect): its driver numbering starts afresh.
    pub fn new_stream(&mut self) {
        self.prev = None;
    }

    /// pinhole's sequence of the last frame, if any.
    pub fn last(&self) -> Option<u64> {
        self.last
    }

    /// The next delivered frame, with the driver's `sequence`. `away` is how many frames the
    /// camera would have sent while it was lost, used for the first frame of a new stream.
    pub fn next(&mut self, driver: u32, away: u64) -> Step {
        let mut step = Step {
            global: 0,
            driver_dropped: 0,
            missed: 0,
            quirk: None,
        };
        step.global = match (self.prev, self.last) {
            // The very first frame keeps the driver's own number, so a recording's sequences
            // match what the driver logged.
            (None, None) => u64::from(driver),
            (None, Some(last)) => {
                step.missed = away;
                last + 1 + away
            }
            (Some((prev, last)), _) => {
                let delta = driver.wrapping_sub(prev);
                if delta == 0 {
                    step.quirk = Some(Quirk::Repeated { driver });
                    last + 1
                } else if delta > u32::MAX / 2 {
                    step.quirk = Some(Quirk::Backwards {
                        from: prev,
                        to: driver,
                    });
                    last + 1
                } else {
                    step.driver_dropped = u64::from(delta - 1);
                    step.missed = step.driver_dropped;
                    last + u64::from(delta)
                }
            }
        };
        self.prev = Some((driver, step.global));
        self.last = Some(step.global);
        step
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(counter: &mut SequenceCounter, seqs: &[u32]) -> Vec<Step> {
        seqs.iter().map(|&s| counter.next(s, 0)).collect()
    }

    #[test]
    fn the_first_frame_keeps_the_driver_number_and_gaps_are_drops() {
        let mut c = SequenceCounter::default();
        let steps = run(&mut c, &[5, 6, 9, 10]);
        let globals: Vec<u64> = steps.iter().map(|s| s.global).collect();
        assert_eq!(globals, [5, 6, 9, 10]);
        let dropped: u64 = steps.iter().map(|s| s.driver_dropped).sum();
        assert_eq!(dropped, 2);
        assert_eq!(steps[2].missed, 2);
        assert!(steps.iter().all(|s| s.quirk.is_none()));
    }

    #[test]
    fn a_repeated_or_backward_driver_number_still_moves_on_by_one_and_drops_nothing() {
        let mut c = SequenceCounter::default();
        let steps = run(&mut c, &[0, 1, 1, 2, 0, 1, 4]);
        let globals: Vec<u64> = steps.iter().map(|s| s.global).collect();
        assert_eq!(globals, [0, 1, 2, 3, 4, 5, 8]);
        assert_eq!(steps[2].quirk, Some(Quirk::Repeated { driver: 1 }));
        assert_eq!(steps[4].quirk, Some(Quirk::Backwards { from: 2, to: 0 }));
        let dropped: u64 = steps.iter().map(|s| s.driver_dropped).sum();
        assert_eq!(dropped, 2, "only the jump from 1 to 4");
        // What the vivid test checks: every number from first to last was either delivered or
        // counted as dropped.
        let delivered = steps.len() as u64 - 1;
        assert_eq!(delivered + dropped, globals[6] - globals[0]);
    }

    #[test]
    fn the_driver_number_wrapping_is_not_a_step_back() {
        let mut c = SequenceCounter::default();
        let steps = run(&mut c, &[u32::MAX - 1, u32::MAX, 0, 2]);
        let globals: Vec<u64> = steps.iter().map(|s| s.global).collect();
        let start = u64::from(u32::MAX - 1);
        assert_eq!(globals, [start, start + 1, start + 2, start + 4]);
        assert!(steps.iter().all(|s| s.quirk.is_none()));
        assert_eq!(steps[3].driver_dropped, 1);
    }

    #[test]
    fn a_new_stream_continues_after_the_frames_missed_while_away() {
        let mut c = SequenceCounter::default();
        run(&mut c, &[100, 101]);
        c.new_stream();
        let s = c.next(0, 7);
        assert_eq!(s.global, 101 + 1 + 7);
        assert_eq!(s.missed, 7);
        assert_eq!(
            s.driver_dropped, 0,
            "frames lost while away are not the driver's drops"
        );
        assert_eq!(c.next(1, 0).global, 110);
    }
}
