//! `pour-model track`: a recorded pour through the served estimator (the
//! inference service's own pipeline, `pour_inference::offline`), one CSV row
//! per model frame.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use pour_features::contract::{FT_RATE_HZ, SAMPLE_RATE_HZ};
use pour_features::resample::resample;
use pour_geometry::{Container, ContainerShape};
use pour_inference::cell::CellConfig;
use pour_inference::offline::{TrackRow, track};
use pour_inference::runner::OnnxModel;
use pour_model::plots::{Chart, Series, line_chart};
use pour_proto::pcm::decode_s16le;
use pour_proto::v1::{ContainerSpec, ProfilePoint};
use pour_recording::Recording;
use pour_sim_io::container_file::parse_container;
use pour_sim_io::wav_file::read_wav_mono;

/// The container JSON `--container FILE.json` takes (heights and radii in mm,
/// from the inner bottom; the last profile point is the rim):
///
///   a cylinder:          {"height_mm": 197, "rim_radius_mm": 31.5}
///   any solid of revolution: {"profile": [[0, 30], [60, 33], [90, 36]]}
///   pour-sim's container file: {"id": "mug", "material": "ceramic",
///                        "mass_g": 300, "profile": [[0, 30], [90, 36]]}
///
/// `mass_g` (the empty container) may be given in every form.
pub const CONTAINER_HELP: &str = "A built-in container (c1..c9) or a JSON file: \
{\"height_mm\": 197, \"rim_radius_mm\": 31.5} for a cylinder, or \
{\"profile\": [[0, 30], [60, 33], [90, 36]]} (height, radius in mm from the inner bottom; \
the last point is the rim), or a pour-sim container file; \"mass_g\" optional";

/// A recording's audio (16 kHz mono) and F/T samples (500 Hz), if any.
type Recorded = (Vec<f32>, Option<Vec<[f32; 6]>>);

#[derive(clap::Args, Debug)]
pub struct TrackArgs {
    /// The pour's sound: a WAV file at any common rate and channel count.
    #[arg(long, required_unless_present = "mcap", conflicts_with = "mcap")]
    audio: Option<PathBuf>,
    /// F/T samples of the source bottle as CSV with a header:
    /// t_s,fx_n,fy_n,fz_n,tx_nm,ty_nm,tz_nm (any rate; t_s from the audio's
    /// first sample). Without F/T the estimate rests on the sound.
    #[arg(long, requires = "audio")]
    ft: Option<PathBuf>,
    /// A cell's recording (MCAP, as `pour-sim generate` or the recorder
    /// writes): its audio and F/T.
    #[arg(long)]
    mcap: Option<PathBuf>,
    #[arg(long, help = CONTAINER_HELP)]
    container: String,
    /// Air temperature, C (the speed of sound).
    #[arg(long, default_value_t = 20.0)]
    temperature_c: f64,
    /// The ONNX model (ONNX Runtime from ORT_DYLIB_PATH).
    #[arg(long, default_value = "models/mpnet.onnx")]
    model: PathBuf,
    /// Where the CSV goes: t_s,h_air_mm,sigma_mm,f1_hz,salience,f1_heard
    /// (1: this frame's resonance moved the track; 0: it coasted),
    /// raw_h_air_mm,weight_model,weight_physics,loudness.
    #[arg(long)]
    out: PathBuf,
    /// Also draw the track (PNG).
    #[arg(long)]
    plot: Option<PathBuf>,
}

pub fn track_cmd(a: TrackArgs) -> Result<()> {
    let shape = read_container(&a.container)?;
    let (audio, ft) = match (&a.audio, &a.mcap) {
        (Some(wav), _) => (
            read_audio(wav)?,
            a.ft.as_deref().map(read_ft_csv).transpose()?,
        ),
        (None, Some(mcap)) => read_mcap(mcap)?,
        (None, None) => bail!("give --audio FILE.wav or --mcap FILE.mcap"),
    };
    let mut model = OnnxModel::load(&a.model)
        .with_context(|| format!("loading {} (is ORT_DYLIB_PATH set?)", a.model.display()))?;
    let cfg = CellConfig {
        temperature_c: a.temperature_c,
        ..CellConfig::default()
    };
    let rows = track(&mut model, shape, cfg, &audio, ft.as_deref())?;
    write_csv(&a.out, &rows)?;
    eprintln!(
        "{} frames ({:.1} s) to {}{}",
        rows.len(),
        rows.last().map_or(0.0, |r| r.t_s),
        a.out.display(),
        if ft.is_some() {
            ""
        } else {
            " (no F/T: the sound alone)"
        }
    );
    if let Some(png) = &a.plot {
        plot(png, &a.container, &rows)?;
    }
    Ok(())
}

/// A built-in by name, or a JSON file in one of the forms of [`CONTAINER_HELP`].
fn read_container(arg: &str) -> Result<ContainerShape> {
    if let Ok(c) = Container::builtin_by_name(arg) {
        return Ok(c.shape().clone());
    }
    let text = std::fs::read_to_string(arg)
        .with_context(|| format!("--container {arg}: not a built-in (c1..c9), and unreadable"))?;
    parse_container_json(&text).with_context(|| format!("--container {arg}"))
}

fn parse_container_json(text: &str) -> Result<ContainerShape> {
    let v: serde_json::Value = serde_json::from_str(text)?;
    if v.get("material").is_some() {
        return Ok(parse_container(text)?.shape().clone());
    }
    let num = |k: &str| v.get(k).and_then(serde_json::Value::as_f64);
    let points: Vec<(f64, f64)> = match (v.get("profile"), num("height_mm"), num("rim_radius_mm")) {
        (Some(p), _, _) => serde_json::from_value::<Vec<[f64; 2]>>(p.clone())?
            .into_iter()
            .map(|[h, r]| (h, r))
            .collect(),
        (None, Some(h), Some(r)) => vec![(0.0, r), (h, r)],
        _ => bail!("a container needs \"profile\", or \"height_mm\" and \"rim_radius_mm\""),
    };
    let height = points.last().map_or(0.0, |p| p.0);
    let spec = ContainerSpec {
        id: v
            .get("id")
            .and_then(|x| x.as_str())
            .unwrap_or("recorded")
            .into(),
        height_mm: num("height_mm").unwrap_or(height) as f32,
        profile: points
            .iter()
            .map(|&(h, r)| ProfilePoint {
                height_mm: h as f32,
                radius_mm: r as f32,
            })
            .collect(),
        mass_g: num("mass_g").unwrap_or(0.0) as f32,
        ..ContainerSpec::default()
    };
    Ok(ContainerShape::from_spec(&spec)?)
}

/// Mono 16 kHz samples of a WAV file.
fn read_audio(path: &Path) -> Result<Vec<f32>> {
    let wav = read_wav_mono(path)?;
    Ok(resample(&wav.samples, wav.sample_rate_hz, SAMPLE_RATE_HZ)?)
}

/// F/T rows of a CSV file, resampled (linearly) to the service's 500 Hz.
fn read_ft_csv(path: &Path) -> Result<Vec<[f32; 6]>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut rows: Vec<(f64, [f32; 6])> = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let v: Vec<f64> = line
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .with_context(|| format!("{}:{}: not 7 numbers", path.display(), i + 1))?;
        let [t, w @ ..] = v.as_slice() else { continue };
        if w.len() != 6 || !v.iter().all(|x| x.is_finite()) {
            bail!(
                "{}:{}: expected t_s and 6 finite values",
                path.display(),
                i + 1
            );
        }
        rows.push((*t, std::array::from_fn(|j| w[j] as f32)));
    }
    let (Some(first), Some(last)) = (rows.first(), rows.last()) else {
        bail!("{}: no F/T rows", path.display());
    };
    let (t0, t1) = (first.0.max(0.0), last.0);
    let n = ((t1 - t0) * f64::from(FT_RATE_HZ)).floor().max(0.0) as usize + 1;
    let mut out = Vec::with_capacity(n);
    let mut j = 0;
    for k in 0..n {
        let t = t0 + k as f64 / f64::from(FT_RATE_HZ);
        while j + 1 < rows.len() && rows[j + 1].0 <= t {
            j += 1;
        }
        let (a, b) = (rows[j], rows[(j + 1).min(rows.len() - 1)]);
        let u = if b.0 > a.0 {
            ((t - a.0) / (b.0 - a.0)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        out.push(std::array::from_fn(|c| {
            a.1[c] + (b.1[c] - a.1[c]) * u as f32
        }));
    }
    Ok(out)
}

/// The audio (16 kHz, by sample index) and F/T (500 Hz) of the one cell of
/// an MCAP recording.
fn read_mcap(path: &Path) -> Result<Recorded> {
    let rec = Recording::read(path)?;
    let Some(cell) = rec.cells.values().next() else {
        bail!("{}: no cell in the recording", path.display());
    };
    let mut audio = Vec::new();
    let base = cell.audio.first().map_or(0, |a| a.first_sample_index);
    for a in &cell.audio {
        if a.sample_rate_hz != SAMPLE_RATE_HZ {
            bail!("{}: audio at {} Hz", path.display(), a.sample_rate_hz);
        }
        let at = (a.first_sample_index - base) as usize;
        let pcm = decode_s16le(&a.pcm_s16le)?;
        if audio.len() < at + pcm.len() {
            audio.resize(at + pcm.len(), 0.0);
        }
        audio[at..at + pcm.len()].copy_from_slice(&pcm);
    }
    let ft: Vec<[f32; 6]> = cell
        .ft
        .iter()
        .flat_map(|b| b.samples.iter())
        .map(|w| w.to_array())
        .collect();
    Ok((audio, (!ft.is_empty()).then_some(ft)))
}

fn write_csv(path: &Path, rows: &[TrackRow]) -> Result<()> {
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
    );
    writeln!(
        f,
        "t_s,h_air_mm,sigma_mm,f1_hz,salience,f1_heard,raw_h_air_mm,weight_model,weight_physics,loudness"
    )?;
    for r in rows {
        writeln!(
            f,
            "{:.3},{:.2},{:.2},{:.1},{:.1},{},{:.2},{:.3},{:.3},{:.3}",
            r.t_s,
            r.h_air_mm,
            r.sigma_mm,
            r.f1_hz,
            r.salience_db,
            u8::from(r.f1_heard),
            r.raw_h_air_mm,
            r.weight_model,
            r.weight_physics,
            r.loudness
        )?;
    }
    f.flush()?;
    Ok(())
}

/// The served air column with its 2-sigma band, and the model's own.
fn plot(path: &Path, title: &str, rows: &[TrackRow]) -> Result<()> {
    let pts = |f: &dyn Fn(&TrackRow) -> f32| -> Vec<(f64, f64)> {
        rows.iter()
            .filter(|r| f(r).is_finite())
            .map(|r| (r.t_s, f64::from(f(r))))
            .collect()
    };
    let banded = |sign: f32| {
        move |r: &TrackRow| {
            if r.sigma_mm > 0.0 {
                r.h_air_mm + sign * 2.0 * r.sigma_mm
            } else {
                f32::NAN
            }
        }
    };
    let series = [
        Series {
            label: "served H_a".into(),
            points: pts(&|r| r.h_air_mm),
            emphasised: true,
        },
        Series {
            label: "model".into(),
            points: pts(&|r| r.raw_h_air_mm),
            emphasised: false,
        },
        Series {
            label: "+2 sigma".into(),
            points: pts(&banded(1.0)),
            emphasised: false,
        },
        Series {
            label: "-2 sigma".into(),
            points: pts(&banded(-1.0)),
            emphasised: false,
        },
    ];
    let top = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.1))
        .fold(10.0f64, f64::max);
    let chart = Chart {
        title: &format!("pour-model track: {title}"),
        x_label: "time (s)",
        y_label: "air column H_a (mm)",
        x: (0.0, rows.last().map_or(1.0, |r| r.t_s.max(1.0))),
        y: (0.0, (top * 1.1).min(400.0)),
    };
    line_chart(path, &chart, &series)
}
