//! One cell's raw signals for its dashboard view: a spectrogram waterfall
//! from its audio (the shared STFT of pour-features, the same the model
//! hears) and its force/torque. Both are kept in bounded rings with sequence
//! numbers, so that any number of watchers read them from their own
//! [`Cursor`]: each gets everything once, in order, with no gap and no
//! duplicate. Sans-IO.
//!
//! A pour's signals are kept whole (90 s at most, [`POUR_COLUMNS`] and
//! [`POUR_FT`]); once it has ended they stay, and what is heard after it
//! goes to a short live ring, so that a view opened later still shows the
//! pour and then continues live.
//!
//! Memory: a recording holds at most 2816 columns of 128 B (352 KiB), 2250
//! F/T points of 40 B (88 KiB), and its live ring 256 columns and 256 points
//! (42 KiB): under 490 KiB, plus the STFT's few KiB of state.

use std::collections::VecDeque;

use pour_features::contract::SAMPLE_RATE_HZ;
use pour_features::frames::mpnet_stft;
use pour_features::stft::{StreamingStft, to_db};
use pour_proto::pcm::decode_s16le_into;
use pour_proto::v1::{AudioFrame, WrenchBatch};

/// Bins shown: 0-4 kHz of the 257 (31.25 Hz each), where air-column
/// resonances and their first harmonics live.
pub const BINS: usize = 128;
/// Every `COLUMN_EVERY`-th STFT frame becomes a column.
const COLUMN_EVERY: u32 = 2;
/// Columns a second: 16 kHz audio, 256-sample hops, every second frame.
pub const COLUMNS_PER_S: f64 = 31.25;
/// dB (of the unnormalised 512-point STFT magnitude) mapped to 0..=255:
/// quiet rooms sit near the bottom, pouring sound fills the upper half.
const DB_MIN: f32 = -60.0;
const DB_MAX: f32 = 40.0;
/// F/T points are means over slots of this much acquisition time: at most
/// 25 a second, more than a chart of a few hundred pixels can show.
pub const FT_SLOT_NS: i64 = 40_000_000;
/// A pour's columns kept: 90 s.
pub const POUR_COLUMNS: usize = 2816;
/// A pour's F/T points kept: 90 s at 25 a second.
pub const POUR_FT: usize = 2250;
/// What is kept of the live signals outside a pour: watchers read every
/// 100 ms, so this is 8 s of slack for a slow one, not history.
pub const LIVE_COLUMNS: usize = 256;
pub const LIVE_FT: usize = 256;

/// A spectrogram column: `BINS` values 0-255 (dB, -60..40), 0 Hz first.
pub type Column = [u8; BINS];
/// An F/T point: [time s (acquisition), Fx, Fy, Fz, |F|] in N.
pub type FtPoint = [f64; 5];

/// From when a cell's signals are kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Since {
    /// From the start of its current (or last) pour.
    PourStart,
    /// From when the gateway heard of a pour already running.
    PourJoined,
    /// From when someone opened the cell (it is not recorded).
    Open,
}

impl Since {
    pub fn as_str(self) -> &'static str {
        match self {
            Since::PourStart => "pour_start",
            Since::PourJoined => "pour_joined",
            Since::Open => "open",
        }
    }
}

/// Items numbered in order; the oldest go beyond `cap`.
#[derive(Debug)]
struct Ring<T> {
    items: VecDeque<T>,
    /// The number of the oldest item kept.
    first: u64,
    cap: usize,
}

impl<T: Clone> Ring<T> {
    fn new(first: u64, cap: usize) -> Self {
        Self {
            items: VecDeque::new(),
            first,
            cap: cap.max(1),
        }
    }

    fn push(&mut self, v: T) {
        if self.items.len() >= self.cap {
            self.items.pop_front();
            self.first += 1;
        } else if self.items.capacity() == 0 {
            // Exactly the bound, once: no doubling past it.
            self.items.reserve_exact(self.cap);
        }
        self.items.push_back(v);
    }

    fn next(&self) -> u64 {
        self.first + self.items.len() as u64
    }

    fn since(&self, seq: u64) -> impl Iterator<Item = &T> {
        self.items
            .iter()
            .skip(seq.saturating_sub(self.first) as usize)
    }
}

/// One signal: the kept part (a pour), then, once it is frozen, the live
/// part after it, numbered on from the kept part's end.
#[derive(Debug)]
struct Channel<T> {
    kept: Ring<T>,
    after: Option<Ring<T>>,
    after_cap: usize,
}

impl<T: Clone> Channel<T> {
    fn new(kept_cap: usize, after_cap: usize) -> Self {
        Self {
            kept: Ring::new(0, kept_cap),
            after: None,
            after_cap,
        }
    }

    fn push(&mut self, v: T) {
        match &mut self.after {
            Some(a) => a.push(v),
            None => self.kept.push(v),
        }
    }

    fn next(&self) -> u64 {
        self.after.as_ref().map_or(self.kept.next(), Ring::next)
    }

    /// Starts keeping anew (the numbers go on).
    fn restart(&mut self, kept_cap: usize) {
        self.kept = Ring::new(self.next(), kept_cap);
        self.after = None;
    }

    /// Keeps what it has; what comes next goes to the short live ring.
    fn freeze(&mut self) {
        if self.after.is_none() {
            self.after = Some(Ring::new(self.kept.next(), self.after_cap));
        }
    }

    /// Everything from number `seq` on, or `None` when some of it is no
    /// longer kept.
    fn since(&self, seq: u64) -> Option<Vec<T>> {
        if seq < self.kept.first {
            return None;
        }
        let mut out: Vec<T> = self.kept.since(seq).cloned().collect();
        if let Some(a) = &self.after {
            if seq.max(self.kept.next()) < a.first {
                return None;
            }
            out.extend(a.since(seq).cloned());
        }
        Some(out)
    }

    fn all(&self) -> Vec<T> {
        let mut out: Vec<T> = self.kept.items.iter().cloned().collect();
        if let Some(a) = &self.after {
            out.extend(a.items.iter().cloned());
        }
        out
    }
}

/// Where one watcher is in a cell's signals.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Cursor {
    epoch: Option<u64>,
    column: u64,
    ft: u64,
}

/// What a watcher has not had yet.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Delta {
    /// Set when this replaces everything the watcher had (its first delta,
    /// a new pour, or a watcher fallen behind what is kept): from when.
    pub reset: Option<Since>,
    /// Columns, oldest first.
    pub columns: Vec<Column>,
    /// F/T points, oldest first.
    pub ft: Vec<FtPoint>,
    /// The numbers of the next column and F/T point: a delta that is not a
    /// reset begins exactly where the previous one ended.
    pub next: [u64; 2],
}

impl Delta {
    pub fn is_empty(&self) -> bool {
        self.reset.is_none() && self.columns.is_empty() && self.ft.is_empty()
    }
}

/// The F/T slot being averaged.
#[derive(Debug, Clone, Copy)]
struct Slot {
    index: i64,
    t_ns: i64,
    sum: [f64; 3],
    n: usize,
}

#[derive(Debug)]
pub struct Signals {
    stft: StreamingStft,
    pcm: Vec<f32>,
    frames: u32,
    slot: Option<Slot>,
    columns: Channel<Column>,
    ft: Channel<FtPoint>,
    /// Bumped at every restart: watchers of an older epoch are reset.
    epoch: u64,
    from: Since,
}

impl Signals {
    fn new(from: Since) -> Self {
        Self {
            stft: StreamingStft::new(mpnet_stft()),
            pcm: Vec::new(),
            frames: 0,
            slot: None,
            columns: Channel::new(POUR_COLUMNS, LIVE_COLUMNS),
            ft: Channel::new(POUR_FT, LIVE_FT),
            epoch: 0,
            from,
        }
    }

    /// Signals kept from a pour's start (or from when it was heard of).
    pub fn recording(from: Since) -> Self {
        Self::new(from)
    }

    /// Signals of a cell that is not recorded: only what comes from now.
    pub fn live() -> Self {
        let mut s = Self::new(Since::Open);
        s.to_live();
        s
    }

    /// A new pour: what was kept goes, and this one is kept from now.
    pub fn restart(&mut self, from: Since) {
        self.epoch += 1;
        self.from = from;
        self.slot = None;
        self.columns.restart(POUR_COLUMNS);
        self.ft.restart(POUR_FT);
    }

    /// No longer recorded: nothing kept, only the live ring.
    pub fn to_live(&mut self) {
        self.epoch += 1;
        self.from = Since::Open;
        self.columns.restart(1);
        self.ft.restart(1);
        self.columns.freeze();
        self.ft.freeze();
    }

    /// The pour has ended: it is kept as it is; later signals go to the
    /// live ring after it.
    pub fn freeze(&mut self) {
        // The pour's last F/T slot is the pour's, not of what comes after.
        if let Some(done) = self.slot.take() {
            self.ft.push(point(&done));
        }
        self.columns.freeze();
        self.ft.freeze();
    }

    /// An audio hop (16 kHz s16le); others are ignored.
    pub fn push_audio(&mut self, frame: &AudioFrame) {
        if frame.sample_rate_hz != SAMPLE_RATE_HZ
            || decode_s16le_into(&frame.pcm_s16le, &mut self.pcm).is_err()
        {
            return;
        }
        let (frames, columns) = (&mut self.frames, &mut self.columns);
        let pcm = std::mem::take(&mut self.pcm);
        self.stft.push(&pcm, |mags| {
            *frames = frames.wrapping_add(1);
            if *frames % COLUMN_EVERY != 0 {
                return;
            }
            let mut db = mags[..BINS.min(mags.len())].to_vec();
            to_db(&mut db);
            let mut col = [0u8; BINS];
            for (c, d) in col.iter_mut().zip(&db) {
                *c = ((d - DB_MIN) / (DB_MAX - DB_MIN) * 255.0).clamp(0.0, 255.0) as u8;
            }
            columns.push(col);
        });
        self.pcm = pcm;
    }

    /// An F/T batch joins its slot's mean; a batch of another slot ends it
    /// as one point (timed at its first batch).
    pub fn push_ft(&mut self, batch: &WrenchBatch) {
        let mut sum = [0.0f64; 3];
        for w in &batch.samples {
            sum[0] += f64::from(w.force_x_n);
            sum[1] += f64::from(w.force_y_n);
            sum[2] += f64::from(w.force_z_n);
        }
        if batch.samples.is_empty() || !sum.iter().all(|v| v.is_finite()) {
            return;
        }
        let t_ns = batch.first_sample_time_ns;
        let index = t_ns.div_euclid(FT_SLOT_NS);
        match &mut self.slot {
            Some(s) if s.index == index => {
                s.sum.iter_mut().zip(sum).for_each(|(a, b)| *a += b);
                s.n += batch.samples.len();
            }
            _ => {
                if let Some(done) = self.slot.take() {
                    self.ft.push(point(&done));
                }
                self.slot = Some(Slot {
                    index,
                    t_ns,
                    sum,
                    n: batch.samples.len(),
                });
            }
        }
    }

    /// What the watcher at `cursor` has not had, moving it on.
    pub fn delta(&self, cursor: &mut Cursor) -> Delta {
        let next = [self.columns.next(), self.ft.next()];
        if cursor.epoch == Some(self.epoch)
            && let (Some(columns), Some(ft)) =
                (self.columns.since(cursor.column), self.ft.since(cursor.ft))
        {
            (cursor.column, cursor.ft) = (next[0], next[1]);
            return Delta {
                reset: None,
                columns,
                ft,
                next,
            };
        }
        *cursor = Cursor {
            epoch: Some(self.epoch),
            column: next[0],
            ft: next[1],
        };
        Delta {
            reset: Some(self.from),
            columns: self.columns.all(),
            ft: self.ft.all(),
            next,
        }
    }
}

fn point(s: &Slot) -> FtPoint {
    let n = s.n as f64;
    let m = s.sum.map(|v| v / n);
    let norm = (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt();
    [s.t_ns as f64 / 1e9, m[0], m[1], m[2], norm]
}

/// Standard base64 (with padding): a column in 172 characters of JSON
/// instead of about 450 as an array, so that 90 s of a pour is ~0.5 MB.
pub fn base64(bytes: &[u8]) -> String {
    const ABC: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            chunk.get(1).copied().unwrap_or(0),
            chunk.get(2).copied().unwrap_or(0),
        ];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for (i, shift) in [18, 12, 6, 0].into_iter().enumerate() {
            if i <= chunk.len() {
                out.push(char::from(ABC[(n >> shift) as usize & 63]));
            } else {
                out.push('=');
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use pour_proto::pcm::encode_s16le;
    use pour_proto::v1::Wrench;

    fn tone(s: &mut Signals, hops: u64) {
        // 1 kHz = bin 32.
        for k in 0..hops {
            let hop: Vec<f32> = (0..256)
                .map(|i| {
                    (2.0 * std::f32::consts::PI * 1000.0 * (k * 256 + i) as f32 / 16_000.0).sin()
                        * 0.5
                })
                .collect();
            s.push_audio(&AudioFrame {
                pcm_s16le: encode_s16le(&hop),
                sample_rate_hz: SAMPLE_RATE_HZ,
                ..AudioFrame::default()
            });
        }
    }

    fn batch(t_ns: i64, fz: f32) -> WrenchBatch {
        WrenchBatch {
            samples: vec![
                Wrench {
                    force_z_n: fz,
                    ..Wrench::default()
                };
                8
            ],
            first_sample_time_ns: t_ns,
            ..WrenchBatch::default()
        }
    }

    #[test]
    fn a_tone_lights_its_bin_and_deltas_do_not_repeat() {
        let mut s = Signals::recording(Since::PourStart);
        let mut c = Cursor::default();
        tone(&mut s, 40);
        let d = s.delta(&mut c);
        assert_eq!(d.reset, Some(Since::PourStart));
        assert!(d.columns.len() >= 18, "{}", d.columns.len());
        let col = d.columns.last().unwrap();
        assert!((0..BINS).all(|b| col[32] >= col[b]), "{col:?}");
        assert!(col[32] > col[16] + 60 && col[32] < 255, "{col:?}");
        assert!(s.delta(&mut c).is_empty(), "nothing new, nothing sent");
        // 16 ms batches: the first two share a 40 ms slot, the third ends it.
        for (t, fz) in [(2_000, -3.0), (2_016, -5.0), (2_048, -1.0)] {
            s.push_ft(&batch(t * 1_000_000, fz));
        }
        assert_eq!(s.delta(&mut c).ft, vec![[2.0, 0.0, 0.0, -4.0, 4.0]]);
    }

    #[test]
    fn f_t_is_at_most_25_points_a_second() {
        let mut s = Signals::recording(Since::PourStart);
        // 10 s of 62.5 batches a second.
        for i in 0..625i64 {
            s.push_ft(&batch(1_000_000_000 + i * 16_000_000, -2.0));
        }
        let ft = s.delta(&mut Cursor::default()).ft;
        assert!((249..=250).contains(&ft.len()), "{}", ft.len());
        assert!(ft.windows(2).all(|w| w[1][0] - w[0][0] > 0.02), "spaced");
    }

    #[test]
    fn a_pour_is_bounded_and_every_watcher_gets_each_item_once() {
        let mut s = Signals::recording(Since::PourStart);
        let (mut early, mut late) = (Cursor::default(), Cursor::default());
        let mut got = Vec::new();
        let fill = |s: &mut Signals, from: u32, to: u32| {
            for i in from..to {
                let mut col = [0u8; BINS];
                col[..4].copy_from_slice(&i.to_le_bytes());
                s.columns.push(col);
            }
        };
        let num = |c: &Column| u32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        // Read in uneven steps while it grows past its bound.
        let mut n = 0;
        for step in [1u32, 7, 100, 0, 2000, 1500, 3] {
            fill(&mut s, n, n + step);
            n += step;
            let d = s.delta(&mut early);
            assert!(d.reset.is_none() || got.is_empty());
            assert_eq!(d.next[0] - d.columns.len() as u64, got.len() as u64);
            got.extend(d.columns.iter().map(num));
        }
        assert_eq!(got, (0..n).collect::<Vec<_>>(), "no gap, no duplicate");
        assert_eq!(s.columns.kept.items.len(), POUR_COLUMNS, "bounded");
        assert!(s.columns.kept.items.capacity() < POUR_COLUMNS + 64);
        // A watcher arriving now gets the last 90 s, then only what is new.
        let d = s.delta(&mut late);
        assert_eq!(d.reset, Some(Since::PourStart));
        assert_eq!(d.columns.len(), POUR_COLUMNS);
        assert_eq!(num(&d.columns[0]), n - POUR_COLUMNS as u32);
        fill(&mut s, n, n + 5);
        let d = s.delta(&mut late);
        assert_eq!(
            d.columns.iter().map(num).collect::<Vec<_>>(),
            (n..n + 5).collect::<Vec<_>>()
        );
        // A watcher that fell behind what is kept starts over, told so.
        fill(&mut s, n + 5, n + 5 + POUR_COLUMNS as u32 + 1);
        let d = s.delta(&mut early);
        assert_eq!(
            (d.reset, d.columns.len()),
            (Some(Since::PourStart), POUR_COLUMNS)
        );
    }

    #[test]
    fn an_ended_pour_stays_and_the_live_signals_follow_it() {
        let mut s = Signals::recording(Since::PourStart);
        let mut watching = Cursor::default();
        tone(&mut s, 40);
        s.push_ft(&batch(1_000_000_000, -1.0));
        let pour = s.delta(&mut watching).columns.len();
        s.freeze();
        s.push_ft(&batch(9_000_000_000, -1.0));
        let ft = s.delta(&mut watching).ft;
        assert_eq!(ft.len(), 1, "the pour's last point, at its end");
        assert!(s.ft.kept.items.len() == 1 && s.ft.after.as_ref().unwrap().items.is_empty());
        tone(&mut s, 400);
        // The watcher goes on from where it was.
        let d = s.delta(&mut watching);
        assert_eq!((d.reset, d.columns.len()), (None, 200));
        tone(&mut s, 4000);
        let d = s.delta(&mut Cursor::default());
        assert_eq!(d.reset, Some(Since::PourStart));
        assert_eq!(
            d.columns.len(),
            pour + LIVE_COLUMNS,
            "the pour, then the latest"
        );
        // A new pour resets every watcher.
        s.restart(Since::PourJoined);
        let d = s.delta(&mut watching);
        assert_eq!((d.reset, d.columns.len()), (Some(Since::PourJoined), 0));
        let mut live = Signals::live();
        tone(&mut live, 1000);
        let d = live.delta(&mut Cursor::default());
        assert_eq!(
            (d.reset, d.columns.len()),
            (Some(Since::Open), LIVE_COLUMNS)
        );
        assert_eq!(live.columns.kept.items.len(), 0);
    }

    #[test]
    fn base64_is_standard() {
        assert_eq!(base64(b""), "");
        assert_eq!(base64(b"f"), "Zg==");
        assert_eq!(base64(b"fo"), "Zm8=");
        assert_eq!(base64(b"foo"), "Zm9v");
        assert_eq!(base64(&[0xff, 0xfe, 0x00, 0x7f]), "//4Afw==");
        assert_eq!(base64(&[0u8; BINS]).len(), 172);
    }
}
