//! The cell's clock against this service's. Audio and F/T are timed by their
//! sample counts from where each stream began, so a step of the cell's clock
//! does not move them; a scale reading carries only the stamp its agent put
//! on it. A stamp that disagrees with the audio's clock by more than a
//! second (the cell's clock stepped, or the scale's host keeps another
//! time) is replaced by the reading's arrival on the audio's clock: an old
//! stamp on a fresh reading would make the level look further along than it
//! is, and stop the pour short.

const MAX_DISAGREEMENT_NS: i64 = 1_000_000_000;

#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct SenderClock {
    /// The newest frame's acquisition time minus its arrival here.
    offset_ns: Option<i64>,
}

impl SenderClock {
    pub(crate) fn frame(&mut self, t_ns: i64, received_ns: i64) {
        self.offset_ns = Some(t_ns - received_ns);
    }

    /// `received_ns` of this service's clock on the cell's.
    pub(crate) fn cell_time(&self, received_ns: i64) -> i64 {
        received_ns.saturating_add(self.offset_ns.unwrap_or(0))
    }

    /// When a scale reading stamped `stamped_ns`, arrived at `received_ns`,
    /// was made, on the audio's clock.
    pub(crate) fn scale_time(&self, stamped_ns: i64, received_ns: i64) -> i64 {
        match self.offset_ns {
            Some(offset) => {
                let expected = received_ns.saturating_add(offset);
                if stamped_ns.abs_diff(expected) > MAX_DISAGREEMENT_NS as u64 {
                    expected
                } else {
                    stamped_ns
                }
            }
            None => stamped_ns,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stamp_that_agrees_is_kept_and_one_that_stepped_is_replaced() {
        let mut c = SenderClock::default();
        assert_eq!(c.scale_time(5, 10), 5);
        c.frame(1_000_000_000, 1_020_000_000);
        // 2 ms of transit: kept as stamped.
        assert_eq!(c.scale_time(2_000_000_000, 2_002_000_000), 2_000_000_000);
        // Stamped 5 s early: timed by arrival on the audio's clock.
        assert_eq!(c.scale_time(-3_000_000_000, 2_002_000_000), 1_982_000_000);
    }
}
