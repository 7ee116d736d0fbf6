//! A cell's audio as a spectrogram Foxglove can show: its Image panel draws
//! `foxglove.RawImage`, and has no panel that turns PCM into a spectrogram.
//! The columns are the dashboard's ([`crate::signals`]: the model's STFT,
//! 0-4 kHz, dB -60..40), in the dashboard's colours, the newest on the
//! right and 4 kHz at the top. Sans-IO: audio frames in, images out.

use std::collections::VecDeque;

use foxglove::schemas::{RawImage, Timestamp};
use pour_proto::v1::AudioFrame;

use crate::signals::{BINS, COLUMNS_PER_S, Column, Cursor, Signals};

/// Columns an image shows: 10.24 s.
pub const WIDTH: usize = 320;
/// New columns between two images: about four images a second.
pub const IMAGE_EVERY: usize = 8;
/// Images a second.
pub const IMAGES_PER_S: f64 = COLUMNS_PER_S / IMAGE_EVERY as f64;

/// The last [`WIDTH`] columns of one cell's audio.
#[derive(Debug)]
pub struct Waterfall {
    signals: Signals,
    cursor: Cursor,
    columns: VecDeque<Column>,
    since_image: usize,
}

impl Default for Waterfall {
    fn default() -> Self {
        Self {
            signals: Signals::live(),
            cursor: Cursor::default(),
            columns: VecDeque::with_capacity(WIDTH),
            since_image: 0,
        }
    }
}

impl Waterfall {
    /// Takes a frame; true when an image is due (every [`IMAGE_EVERY`] columns).
    pub fn push(&mut self, frame: &AudioFrame) -> bool {
        self.signals.push_audio(frame);
        let delta = self.signals.delta(&mut self.cursor);
        for col in delta.columns {
            if self.columns.len() == WIDTH {
                self.columns.pop_front();
            }
            self.columns.push_back(col);
            self.since_image += 1;
        }
        if self.since_image >= IMAGE_EVERY {
            self.since_image = 0;
            return true;
        }
        false
    }

    /// The image now, stamped `time_ns`: [`WIDTH`] × [`BINS`] `rgb8`, with
    /// black on the left until the columns fill it.
    pub fn image(&self, time_ns: u64, frame_id: &str) -> RawImage {
        let step = WIDTH * 3;
        let mut data = vec![0u8; step * BINS];
        let blank = WIDTH - self.columns.len();
        for (x, col) in self.columns.iter().enumerate() {
            for (bin, &v) in col.iter().enumerate() {
                let i = (BINS - 1 - bin) * step + (blank + x) * 3;
                data[i..i + 3].copy_from_slice(&colour(v));
            }
        }
        RawImage {
            timestamp: Some(Timestamp::new(
                (time_ns / 1_000_000_000) as u32,
                (time_ns % 1_000_000_000) as u32,
            )),
            frame_id: frame_id.to_owned(),
            width: WIDTH as u32,
            height: BINS as u32,
            encoding: "rgb8".to_owned(),
            step: step as u32,
            data: data.into(),
        }
    }
}

/// The dashboard's palette (`drawColumns` in `web/ui/app.js`): black, red,
/// yellow, white as the level rises.
pub fn colour(level: u8) -> [u8; 3] {
    let v = f32::from(level) / 255.0;
    let c = |x: f32| (x * 255.0).clamp(0.0, 255.0) as u8;
    [
        c(3.0 * v),
        c(3.0 * v - 1.0),
        ((3.0 * v - 2.0) * 255.0 + 60.0 * (1.0 - v)).clamp(0.0, 255.0) as u8,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use pour_features::contract::{HOP, SAMPLE_RATE_HZ};

    /// A hop of a pure tone at `hz`, continuing from sample `n0`.
    fn tone(hz: f32, n0: usize) -> AudioFrame {
        let pcm: Vec<u8> = (n0..n0 + HOP)
            .flat_map(|n| {
                let t = n as f32 / SAMPLE_RATE_HZ as f32;
                (((2.0 * std::f32::consts::PI * hz * t).sin() * 8000.0) as i16).to_le_bytes()
            })
            .collect();
        AudioFrame {
            sample_rate_hz: SAMPLE_RATE_HZ,
            pcm_s16le: pcm,
            ..Default::default()
        }
    }

    #[test]
    fn a_tone_is_a_bright_row_at_its_frequency_from_the_top_down() {
        let mut w = Waterfall::default();
        let mut images = 0;
        let hops = 400;
        for k in 0..hops {
            images += usize::from(w.push(&tone(1000.0, k * HOP)));
        }
        // Every other hop is a column.
        let columns = hops / 2;
        assert!(
            (columns / IMAGE_EVERY).abs_diff(images) <= 1,
            "{images} images"
        );
        let img = w.image(1_500_000_000, "demo/c1");
        assert_eq!((img.width, img.height, img.step), (320, 128, 960));
        assert_eq!(img.data.len(), 960 * 128);
        assert_eq!(img.encoding, "rgb8");
        let ts = img.timestamp.unwrap();
        assert_eq!((ts.sec(), ts.nsec()), (1, 500_000_000));
        // 1 kHz is bin 32 of 31.25 Hz: row 127 - 32 from the top.
        let red = |row: usize, x: usize| img.data[row * 960 + x * 3];
        let x = WIDTH - 1;
        let brightest = (0..128).max_by_key(|&r| red(r, x)).unwrap();
        assert!(
            (brightest as i64 - (127 - 32)).abs() <= 1,
            "row {brightest}"
        );
        // The left is black until 320 columns have come.
        assert_eq!(&img.data[0..3], &[0, 0, 0]);
        assert!(red(brightest, WIDTH - columns + 5) > 0);
    }

    #[test]
    fn the_palette_rises_from_black_to_white() {
        assert_eq!(colour(0), [0, 0, 0]);
        assert_eq!(colour(255), [255, 255, 255]);
        let sum = |c: [u8; 3]| c.iter().map(|&v| u32::from(v)).sum::<u32>();
        assert!((1..=255).all(|l| sum(colour(l)) + 1 >= sum(colour(l - 1))));
    }
}
