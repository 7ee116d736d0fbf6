//! While liquid flows in, the air column only shortens, so its resonance
//! only rises. A track whose f1 falls during a flow is a tone that happens
//! to look like a column (a joint's whine slowing as the arm settles into
//! the pour, with its third harmonic for a comb), and its readings would
//! lengthen the served air column while the level rises: they are refused.
//! The track itself is left to the tracker: told to drop such a lock, it
//! took worse ones on real recordings (docs/resonance.md). Sans-IO: frames
//! are counted by their index.

/// How far back a track's f1 is compared, frames (0.38 s at 62.5 Hz): long
/// enough for a slowing whine to fall clear of the track's own scatter,
/// short enough that few of its readings reach the filter first.
const WINDOW_FRAMES: u64 = 24;
/// The fall below the highest f1 of the window that no filling column
/// makes: this share of it, or this many of the track's sigmas when more
/// (a lock just taken on a faint column scatters by several percent).
const FALL: f32 = 0.05;
const FALL_SIGMAS: f32 = 3.0;
/// A step between updated frames beyond this, relative, is a new track
/// (the tracker moved its lock), whose history starts afresh.
const NEW_TRACK: f32 = 0.08;

/// What the guard makes of one updated frame's f1.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// The track behaves as a filling column can.
    Rising,
    /// The track has fallen during the flow: not the air column.
    Falling,
}

/// The recent course of the tracked f1.
#[derive(Debug, Clone, Default)]
pub struct RisingGuard {
    /// (frame index, f1 Hz) of the current track's updated frames within
    /// the window, oldest first.
    recent: Vec<(u64, f32)>,
}

impl RisingGuard {
    /// Forgets the track (the tracker has none).
    pub fn forget(&mut self) {
        self.recent.clear();
    }

    /// One updated frame `frame` with f1 `f1_hz` of sigma `sigma_hz`;
    /// `flowing`: liquid is flowing in (only then must f1 rise).
    pub fn observe(&mut self, frame: u64, f1_hz: f32, sigma_hz: f32, flowing: bool) -> Verdict {
        if self
            .recent
            .last()
            .is_some_and(|&(_, f)| (f1_hz - f).abs() > NEW_TRACK * f)
        {
            self.forget();
        }
        self.recent.retain(|&(i, _)| i + WINDOW_FRAMES >= frame);
        self.recent.push((frame, f1_hz));
        if !flowing {
            return Verdict::Rising;
        }
        let highest = self.recent.iter().map(|r| r.1).fold(f1_hz, f32::max);
        if f1_hz < highest - (FALL * highest).max(FALL_SIGMAS * sigma_hz) {
            Verdict::Falling
        } else {
            Verdict::Rising
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A run of frames from `f0` Hz changing by `per_frame` (relative).
    fn course(guard: &mut RisingGuard, from: u64, n: u64, f0: f32, per_frame: f32) -> Vec<Verdict> {
        (0..n)
            .map(|k| guard.observe(from + k, f0 * (1.0 + per_frame).powi(k as i32), 2.0, true))
            .collect()
    }

    #[test]
    fn a_filling_column_passes() {
        let mut g = RisingGuard::default();
        let v = course(&mut g, 100, 200, 800.0, 0.001);
        assert!(v.iter().all(|v| *v == Verdict::Rising), "{v:?}");
    }

    #[test]
    fn a_track_held_before_the_flow_counts_its_history() {
        let mut g = RisingGuard::default();
        for k in 0..30 {
            assert_eq!(g.observe(k, 1300.0, 2.0, false), Verdict::Rising);
        }
        assert_eq!(g.observe(30, 1301.0, 2.0, true), Verdict::Rising);
    }

    #[test]
    fn a_whine_slowing_during_the_flow_is_refused_within_a_window() {
        let mut g = RisingGuard::default();
        for k in 0..30 {
            g.observe(k, 1300.0, 2.0, false);
        }
        // Falling 0.5 % per frame (the simulated joint settling): refused
        // from the 5 % on, for as long as it falls.
        let v = course(&mut g, 30, 60, 1300.0, -0.005);
        let first = v.iter().position(|v| *v == Verdict::Falling).unwrap();
        assert!(first <= 12, "{v:?}");
        assert!(v[first..].iter().all(|v| *v == Verdict::Falling), "{v:?}");
        // ...and a scatter of a percent on a steady column is not a fall.
        let mut g = RisingGuard::default();
        for k in 0..200 {
            let f = 900.0 * (1.0 + 0.01 * ((k % 7) as f32 / 3.0 - 1.0));
            assert_ne!(g.observe(k, f, 2.0, true), Verdict::Falling, "{k}");
        }
    }

    #[test]
    fn a_faint_new_lock_may_scatter_by_its_own_sigma() {
        // 6 % down and back within the window, at a sigma of 25 Hz.
        let mut g = RisingGuard::default();
        for (k, f) in [980.0, 975.0, 960.0, 950.0, 935.0, 928.0, 945.0, 960.0]
            .iter()
            .enumerate()
        {
            assert_ne!(g.observe(k as u64, *f, 25.0, true), Verdict::Falling, "{k}");
        }
    }

    #[test]
    fn a_moved_lock_starts_its_history_afresh() {
        let mut g = RisingGuard::default();
        course(&mut g, 0, 40, 1300.0, 0.0);
        assert_eq!(g.observe(40, 850.0, 2.0, true), Verdict::Rising);
    }
}
