//! `pour-edge replay`: a recording played back onto Zenoh as live cells,
//! every cell it holds, through [`crate::load::replay`]. Files cut short by
//! a crash are read up to where they end.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Result;
use pour_proto::keys::CellId;
use pour_recording::Recording;

use crate::args::SiteArgs;
use crate::replay::Timeline;
use crate::{load, shutdown};

/// The flags of `pour-edge replay`.
#[derive(clap::Args, Debug)]
pub struct ReplayArgs {
    #[command(flatten)]
    pub site: SiteArgs,
    /// The recording.
    pub file: PathBuf,
    /// Play again and again (default: once, as long as the longest cell).
    #[arg(long = "loop")]
    pub repeat: bool,
    /// Stream seconds per second (timestamps then run ahead of the
    /// clock; the inference service refuses data 10 s ahead).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Also publish the simulator's ground truth, if recorded.
    #[arg(long)]
    pub truth: bool,
}

impl ReplayArgs {
    /// The cells of the recording renamed into this site, each with its
    /// timeline; cells without audio are left out (and said so).
    pub fn cells(&self) -> Result<(Vec<CellId>, Vec<Arc<Timeline>>)> {
        let speed = self.speed;
        anyhow::ensure!(
            speed.is_finite() && (0.01..=100.0).contains(&speed),
            "--speed must be within 0.01-100"
        );
        self.site.validate()?;
        let file = &self.file;
        let rec = Recording::recover(file)?;
        if let Some(why) = &rec.truncated {
            tracing::warn!(
                "{} ends early ({why}); playing what it holds",
                file.display()
            );
        }
        let mut ids = Vec::new();
        let mut timelines = Vec::new();
        for (id, cell) in &rec.cells {
            match Timeline::from_recording(cell) {
                Ok(t) => {
                    ids.push(self.site.cell(id.cell())?);
                    timelines.push(Arc::new(t));
                }
                Err(e) => tracing::warn!(cell = %id, "not replayed: {e}"),
            }
        }
        anyhow::ensure!(!ids.is_empty(), "no cell with audio in {}", file.display());
        Ok((ids, timelines))
    }

    /// `pour-edge replay`: plays until the recording ends (or Ctrl-C), then
    /// prints what it published.
    pub async fn execute(self) -> Result<()> {
        let (ids, timelines) = self.cells()?;
        let session = pour_zenoh::open(&self.site.zenoh).await?;
        let (truth, repeat, speed) = (self.truth, self.repeat, self.speed);
        let report = shutdown::on_thread("replay", move |stop| {
            load::replay(&session, &ids, &timelines, truth, repeat, speed, stop)
        })
        .await?;
        println!(
            "replayed {} messages in {:.1} s",
            report.messages, report.seconds
        );
        Ok(())
    }
}
