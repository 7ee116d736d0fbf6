//! `pour-sim compare-real`: the simulator checked against real sound. Real
//! recordings and simulated pours are measured with the same statistics
//! (`pour_sim_io::sound_stats`), drawn as spectrograms, and written as one
//! markdown report that lists, automatically, where real sound falls
//! outside what the simulator made.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use plotters::prelude::{BitMapBackend, IntoDrawingArea};
use pour_features::contract::{HOP, SAMPLE_RATE_HZ};
use pour_features::resample::resample;
use pour_features::stft::{Stft, StftConfig, to_db};
use pour_sim::params::AcousticRanges;
use pour_sim::{Cell, OpenLoop, Scenario, StepOutput};
use pour_sim_io::export::heat;
use pour_sim_io::sound_stats::{ClipStats, StatsConfig, clip_stats};
use pour_sim_io::wav_file::read_wav_mono;

use crate::render::container;

#[derive(clap::Args, Debug)]
pub struct CompareArgs {
    /// Directory of real recordings: every *.wav in it (any rate, mixed to mono).
    #[arg(long, default_value = "data/real-audio")]
    real: PathBuf,
    /// Containers to simulate, comma separated: built-ins 1-9 or JSON files.
    #[arg(long, default_value = "1,2,3", value_delimiter = ',')]
    containers: Vec<String>,
    /// Seeds, comma separated: one simulated pour per container and seed.
    #[arg(long, default_value = "1,2", value_delimiter = ',')]
    seeds: Vec<u64>,
    /// Stop each simulated pour when its target is this fraction full.
    #[arg(long, default_value_t = 0.85)]
    fill: f64,
    /// Acoustic randomisation of the simulated pours: original or widened.
    #[arg(long, default_value = "original")]
    acoustics: AcousticRanges,
    /// The report; its spectrograms go to a directory of the same stem
    /// (docs/results/sim-vs-real/*.png for the default).
    #[arg(long, default_value = "docs/results/sim-vs-real.md")]
    report: PathBuf,
}

/// One measured clip, real or simulated.
struct Clip {
    name: String,
    real: bool,
    what: String,
    stats: ClipStats,
}

/// Longest simulated pour, s (a pour that never fills stops here).
const MAX_POUR_S: f64 = 90.0;
/// Spectrogram size, pixels: the same for every clip, so they sit side by
/// side, and small enough to commit (0-8 kHz over the height).
const PNG_SIZE: (u32, u32) = (640, 240);
/// Colour range of the spectrograms below each clip's loudest bin, dB.
const PNG_RANGE_DB: f32 = 70.0;

pub fn compare(a: CompareArgs) -> Result<()> {
    if a.seeds.is_empty() || a.containers.is_empty() {
        bail!("need at least one container and one seed to simulate");
    }
    if !(0.05..=1.0).contains(&a.fill) {
        bail!("--fill {} is outside 0.05-1", a.fill);
    }
    let png_dir = a.report.with_extension("");
    std::fs::create_dir_all(&png_dir).with_context(|| format!("creating {}", png_dir.display()))?;
    let cfg = StatsConfig::default();
    let mut clips = Vec::new();
    for path in real_wavs(&a.real)? {
        clips.push(measure_real(&path, &png_dir, &cfg)?);
    }
    for spec in &a.containers {
        for &seed in &a.seeds {
            clips.push(measure_sim(spec, seed, &a, &png_dir, &cfg)?);
        }
    }
    let md = report(&a, &clips, &png_dir, &cfg);
    std::fs::write(&a.report, md).with_context(|| format!("writing {}", a.report.display()))?;
    let outside = STATS
        .iter()
        .map(|s| outside(s, &clips).len())
        .sum::<usize>();
    println!(
        "{} real and {} simulated clips; {outside} real values outside the simulated range; wrote {} and {}/",
        clips.iter().filter(|c| c.real).count(),
        clips.iter().filter(|c| !c.real).count(),
        a.report.display(),
        png_dir.display()
    );
    Ok(())
}

/// The WAV files of `dir`, sorted by name.
fn real_wavs(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut wavs: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("wav")))
        .collect();
    wavs.sort();
    if wavs.is_empty() {
        bail!("no .wav files in {}", dir.display());
    }
    Ok(wavs)
}

fn to_model_rate(samples: &[f32], rate: u32) -> Result<Vec<f32>> {
    if rate == SAMPLE_RATE_HZ {
        return Ok(samples.to_vec());
    }
    Ok(resample(samples, rate, SAMPLE_RATE_HZ)?)
}

/// Measures and draws `signal` (16 kHz) as `name`.
fn measure(
    name: String,
    real: bool,
    what: String,
    signal: &[f32],
    png_dir: &Path,
    cfg: &StatsConfig,
) -> Result<Clip> {
    let stats =
        clip_stats(signal, cfg).with_context(|| format!("{name}: shorter than one 32 ms frame"))?;
    let png = png_dir.join(format!("{name}.png"));
    write_spectrogram(&png, signal)?;
    Ok(Clip {
        name,
        real,
        what,
        stats,
    })
}

fn measure_real(path: &Path, png_dir: &Path, cfg: &StatsConfig) -> Result<Clip> {
    let wav = read_wav_mono(path)?;
    let signal = to_model_rate(&wav.samples, wav.sample_rate_hz)
        .with_context(|| format!("resampling {}", path.display()))?;
    let name = path
        .file_stem()
        .map_or_else(|| "clip".into(), |s| s.to_string_lossy().into_owned());
    let what = format!("real, {} Hz", wav.sample_rate_hz);
    measure(name, true, what, &signal, png_dir, cfg)
}

/// One clean open-loop pour, as `render` and the offline tests run it:
/// from the start of the recording until the bottle is upright again.
fn measure_sim(
    spec: &str,
    seed: u64,
    a: &CompareArgs,
    png_dir: &Path,
    cfg: &StatsConfig,
) -> Result<Clip> {
    let fill = a.fill;
    let s = Scenario {
        acoustics: a.acoustics,
        ..Scenario::new(container(spec)?, seed).fill_the_bottle()
    };
    let rate = s.mic_rate_hz;
    let mut cell = Cell::new(s)?;
    let mut driver = OpenLoop::new(0.5, fill);
    let mut out = StepOutput::default();
    let mut audio = Vec::new();
    while cell.time_s() < MAX_POUR_S {
        driver.drive(&mut cell);
        cell.step(0.016, &mut out);
        audio.extend_from_slice(&out.audio);
        let t = out.truth;
        if driver.stopped() && t.tilt_deg == 0.0 && t.in_flight_ml == 0.0 {
            break;
        }
    }
    let signal = to_model_rate(&audio, rate)?;
    let stem: String = spec.chars().filter(char::is_ascii_alphanumeric).collect();
    let name = format!("sim-c{}-seed{seed}", stem.trim_start_matches('c'));
    let what = format!(
        "simulated, {}, clean, {}",
        cell.scenario().container.name,
        a.acoustics.name()
    );
    measure(name, false, what, &signal, png_dir, cfg)
}

/// A dB spectrogram of `signal` (16 kHz, the model's STFT), 0-8 kHz: each
/// column the mean of the frames it covers, colour over [`PNG_RANGE_DB`].
fn write_spectrogram(path: &Path, signal: &[f32]) -> Result<()> {
    let mut frames = Stft::new(StftConfig::MPNET).frames(signal);
    frames.iter_mut().for_each(|f| to_db(f));
    let top = frames.iter().flatten().fold(f32::MIN, |a, &b| a.max(b));
    let (w, h) = PNG_SIZE;
    let (n, bins) = (frames.len(), StftConfig::MPNET.bins());
    let err = |e: &dyn std::fmt::Display| anyhow!("drawing {}: {e}", path.display());
    let root = BitMapBackend::new(path, PNG_SIZE).into_drawing_area();
    for x in 0..w as usize {
        let k0 = x * n / w as usize;
        let cols = &frames[k0..((x + 1) * n / w as usize).max(k0 + 1).min(n)];
        for y in 0..h as usize {
            let bin = (h as usize - 1 - y) * bins / h as usize;
            let db = cols.iter().map(|f| f[bin]).sum::<f32>() / cols.len() as f32;
            let colour = heat((db - top + PNG_RANGE_DB) / PNG_RANGE_DB);
            root.draw_pixel((x as i32, y as i32), &colour)
                .map_err(|e| err(&e))?;
        }
    }
    root.present().map_err(|e| err(&e))
}

/// A compared statistic, with what to widen when real sound falls below or
/// above the simulated range (parameters of `docs/sim.md`).
struct Stat {
    name: &'static str,
    unit: &'static str,
    get: fn(&ClipStats) -> Option<f64>,
    if_below: &'static str,
    if_above: &'static str,
}

const STRONGER_RESONANCE: &str = "real resonances stand out further above their floor than simulated ones: widen acoustic.q_scale and acoustic.cavity_gain upwards, and acoustic.jet_noise_gain downwards (the simulated broadband hiss is the floor they stand on)";
const WEAKER_RESONANCE: &str = "real resonances stand out less than simulated ones: widen acoustic.q_scale and acoustic.cavity_gain downwards and acoustic.direct_gain upwards (more sound that bypasses the air column)";
const LOST_MORE_OFTEN: &str = "the tracker holds real resonances in fewer frames than simulated ones: real flow brings competing peaks and transients that the clean, steady simulated pours lack; train with the noise augmentation (its music and babble carry tonal peaks) and widen what the simulator makes besides the air column (acoustic.direct_gain upwards, and the transients under clicks)";

const STATS: &[Stat] = &[
    Stat {
        name: "salience, median",
        unit: "dB",
        get: |s| s.salience_median_db,
        if_below: WEAKER_RESONANCE,
        if_above: STRONGER_RESONANCE,
    },
    Stat {
        name: "salience, 90th percentile",
        unit: "dB",
        get: |s| s.salience_p90_db,
        if_below: WEAKER_RESONANCE,
        if_above: STRONGER_RESONANCE,
    },
    Stat {
        name: "tracker locked and updated",
        unit: "%",
        get: |s| Some(100.0 * s.locked_share),
        if_below: LOST_MORE_OFTEN,
        if_above: "the tracker follows real sound more often than simulated sound: nothing to widen for the estimator",
    },
    Stat {
        name: "3rd harmonic re 1st, median",
        unit: "dB",
        get: |s| s.h3_median_db,
        if_below: "the real 3rd mode is weaker: widen acoustic.tube_lowpass_ratio downwards (its loop low-pass closer to f1)",
        if_above: "the real 3rd mode is stronger: widen acoustic.tube_lowpass_ratio upwards",
    },
    Stat {
        name: "5th harmonic re 1st, median",
        unit: "dB",
        get: |s| s.h5_median_db,
        if_below: "the real 5th mode is weaker: widen acoustic.tube_lowpass_ratio downwards (its loop low-pass closer to f1)",
        if_above: "the real 5th mode is stronger: widen acoustic.tube_lowpass_ratio upwards",
    },
    Stat {
        name: "spectral tilt 200 Hz-7 kHz, median",
        unit: "dB/oct",
        get: |s| s.tilt_db_per_octave,
        if_below: "real sound is darker (steeper roll-off): widen acoustic.mic_lowpass_hz downwards and acoustic.jet_noise_gain downwards",
        if_above: "real sound is brighter (flatter spectrum): widen acoustic.jet_noise_gain and acoustic.mic_peak_db upwards and acoustic.mic_lowpass_hz towards 11 kHz and above (splash and turbulence hiss)",
    },
    Stat {
        name: "clicks (transient onsets)",
        unit: "/s",
        get: |s| Some(s.clicks_per_s),
        if_below: "real flow has fewer distinct transients: a denser, smoother bubble texture (acoustic.bubble_rate upwards, smaller bubbles)",
        if_above: "real flow has more distinct transients (single bubbles, splashes, drips): widen acoustic.bubble_rate downwards and acoustic.bubble_r_max_mm upwards, so single bubbles stand out of the texture",
    },
    Stat {
        name: "broadband level during flow",
        unit: "dBFS",
        get: |s| Some(s.flow_level_dbfs),
        if_below: "real recordings are quieter: widen acoustic.mic_gain downwards and acoustic.mic_distance_m upwards",
        if_above: "real recordings are louder: widen acoustic.mic_gain upwards and acoustic.mic_distance_m downwards",
    },
    Stat {
        name: "flow over background",
        unit: "dB",
        get: |s| Some(s.flow_over_background_db),
        if_below: "the real background is closer to the pour (room noise, and clips cut inside the pour): the clean simulated pours have only acoustic.mic_self_noise under them; train with the noise augmentation at SNRs down to this margin, or widen acoustic.mic_self_noise and acoustic.room_wet upwards",
        if_above: "real recordings are cleaner than simulated ones: widen acoustic.mic_self_noise downwards",
    },
];

fn fmt(v: Option<f64>) -> String {
    v.map_or_else(|| "n/a".into(), |v| format!("{v:.1}"))
}

/// Simulated min..max of a statistic.
fn sim_range(stat: &Stat, clips: &[Clip]) -> Option<(f64, f64)> {
    let vals: Vec<f64> = clips
        .iter()
        .filter(|c| !c.real)
        .filter_map(|c| (stat.get)(&c.stats))
        .collect();
    let lo = vals.iter().copied().reduce(f64::min)?;
    Some((lo, vals.iter().copied().fold(lo, f64::max)))
}

/// Real clips outside the simulated range: (clip, value, signed distance
/// beyond the nearer end: negative below, positive above).
fn outside<'a>(stat: &Stat, clips: &'a [Clip]) -> Vec<(&'a Clip, f64, f64)> {
    let Some((lo, hi)) = sim_range(stat, clips) else {
        return Vec::new();
    };
    clips
        .iter()
        .filter(|c| c.real)
        .filter_map(|c| (stat.get)(&c.stats).map(|v| (c, v)))
        .filter_map(|(c, v)| {
            let beyond = if v < lo {
                v - lo
            } else if v > hi {
                v - hi
            } else {
                0.0
            };
            (beyond != 0.0).then_some((c, v, beyond))
        })
        .collect()
}

fn report(a: &CompareArgs, clips: &[Clip], png_dir: &Path, cfg: &StatsConfig) -> String {
    let mut md = String::new();
    header(&mut md, a, cfg);
    per_clip_table(&mut md, clips);
    range_table(&mut md, clips);
    spectrograms(&mut md, clips, png_dir);
    findings(&mut md, clips);
    md
}

fn header(md: &mut String, a: &CompareArgs, cfg: &StatsConfig) {
    let seeds: Vec<String> = a.seeds.iter().map(u64::to_string).collect();
    let _ = write!(
        md,
        "# The simulator against real sound\n\n\
         Generated by `scripts/sim-vs-real.sh` (do not edit): `pour-sim compare-real --real {} \
         --containers {} --seeds {} --fill {} --acoustics {} --report {}`.\n\n\
         Real: every WAV of `{}` (public recordings, see its README; geometry unknown). \
         Simulated: one clean open-loop pour per container and seed (`Scenario::new(container, seed)\
         .fill_the_bottle()`, every randomised parameter drawn from the seed, the acoustic ones from the {} ranges \
         (`pour_sim::params::AcousticRanges`), stopped {:.0} % full), \
         from the start of the recording until the bottle is upright again. Everything is resampled \
         to 16 kHz and measured by `pour_sim_io::sound_stats` in the model's frames (32 ms, hop 16 ms):\n\n\
         - **flow frames**: frames whose RMS is at most {:.0} dB below the level of the clip's loudest \
         {:.0} % of frames; every statistic but the background is over these only.\n\
         - **salience**: how far the resonance tracker's best comb (f1, 3 f1, 5 f1) stands above the \
         spectral floor (`pour_features::resonance`, default configuration; white noise alone \
         gives about 9 dB); median and 90th percentile; and the share of flow frames in which the \
         tracker is locked and its measurement moved the track.\n\
         - **3rd / 5th harmonic**: that comb's 3rd and 5th teeth relative to its first, dB (median).\n\
         - **spectral tilt**: least-squares slope of third-octave band levels (dB) against log2 \
         frequency, {:.0}-{:.0} Hz, dB/octave (median over frames).\n\
         - **clicks**: onsets of {:.0} Hz high-passed energy in {:.0} ms blocks rising above {:.0} times \
         the running median of {:.0} ms around them, per second of flow.\n\
         - **broadband level**: RMS over the flow frames, dBFS, and its margin over the mean power \
         of the quietest {:.0} % of frames above {:.0} dBFS (the background; digital silence, a clip's \
         zero padding, left out; in a clip cut from inside a pour this is the quietest flow).\n\n",
        a.real.display(),
        a.containers.join(","),
        seeds.join(","),
        a.fill,
        a.acoustics.name(),
        a.report.display(),
        a.real.display(),
        a.acoustics.name(),
        100.0 * a.fill,
        cfg.flow_window_db,
        100.0 * cfg.loud_share,
        cfg.tilt_band_hz.0,
        cfg.tilt_band_hz.1,
        cfg.click_highpass_hz,
        1000.0 * cfg.click_block as f64 / f64::from(SAMPLE_RATE_HZ),
        cfg.click_factor,
        1000.0 * cfg.click_median_blocks as f64 * cfg.click_block as f64
            / f64::from(SAMPLE_RATE_HZ),
        100.0 * cfg.background_share,
        cfg.silence_dbfs,
    );
}

fn per_clip_table(md: &mut String, clips: &[Clip]) {
    md.push_str("## Per clip\n\n| clip | what | s | flow s |");
    for s in STATS {
        let _ = write!(md, " {} ({}) |", s.name, s.unit);
    }
    md.push_str("\n|---|---|---|---|");
    md.push_str(&"---|".repeat(STATS.len()));
    md.push('\n');
    for c in clips {
        let flow_s = c.stats.flow_frames as f64 * HOP as f64 / f64::from(SAMPLE_RATE_HZ);
        let _ = write!(
            md,
            "| `{}` | {} | {:.1} | {:.1} |",
            c.name, c.what, c.stats.seconds, flow_s
        );
        for s in STATS {
            let _ = write!(md, " {} |", fmt((s.get)(&c.stats)));
        }
        md.push('\n');
    }
}

fn range_table(md: &mut String, clips: &[Clip]) {
    md.push_str("\n## Ranges\n\n| statistic | real min..max | simulated min..max | real clips outside |\n|---|---|---|---|\n");
    for s in STATS {
        let range = |real: bool| {
            let v: Vec<f64> = clips
                .iter()
                .filter(|c| c.real == real)
                .filter_map(|c| (s.get)(&c.stats))
                .collect();
            let lo = v.iter().copied().reduce(f64::min);
            let hi = v.iter().copied().reduce(f64::max);
            format!("{}..{}", fmt(lo), fmt(hi))
        };
        let n_real = clips.iter().filter(|c| c.real).count();
        let _ = writeln!(
            md,
            "| {} ({}) | {} | {} | {} of {n_real} |",
            s.name,
            s.unit,
            range(true),
            range(false),
            outside(s, clips).len()
        );
    }
}

/// Real and simulated spectrograms side by side, in pairs.
fn spectrograms(md: &mut String, clips: &[Clip], png_dir: &Path) {
    let dir = png_dir
        .file_name()
        .map_or_else(String::new, |d| d.to_string_lossy().into_owned());
    let real: Vec<&Clip> = clips.iter().filter(|c| c.real).collect();
    let sim: Vec<&Clip> = clips.iter().filter(|c| !c.real).collect();
    let _ = write!(
        md,
        "\n## Spectrograms\n\n0-8 kHz (linear, bottom to top), time left to right (each image \
         spans its whole clip), colour from black {PNG_RANGE_DB:.0} dB below the clip's loudest bin \
         to yellow at it.\n\n| real | simulated |\n|---|---|\n",
    );
    let cell = |c: Option<&&Clip>| {
        c.map_or_else(String::new, |c| {
            format!(
                "`{}`, {:.1} s<br>![{0}]({dir}/{0}.png)",
                c.name, c.stats.seconds
            )
        })
    };
    for i in 0..real.len().max(sim.len()) {
        let _ = writeln!(md, "| {} | {} |", cell(real.get(i)), cell(sim.get(i)));
    }
}

fn findings(md: &mut String, clips: &[Clip]) {
    let n_sim = clips.iter().filter(|c| !c.real).count();
    let _ = write!(
        md,
        "\n## Where real sound falls outside the simulator\n\n\
         Each statistic for which a real clip lies outside the min..max of the {n_sim} simulated \
         pours (a sample of the randomisation, not its bounds). This report does not change the \
         simulator's randomisation; the recommendations below say what to widen.\n\n"
    );
    let mut advice: Vec<(Vec<&str>, &str)> = Vec::new();
    for s in STATS {
        let out = outside(s, clips);
        let Some((lo, hi)) = sim_range(s, clips).filter(|_| !out.is_empty()) else {
            continue;
        };
        let _ = writeln!(
            md,
            "- **{}** (simulated {lo:.1}..{hi:.1} {}):",
            s.name, s.unit
        );
        for (c, v, beyond) in &out {
            let side = if *beyond < 0.0 { "below" } else { "above" };
            let _ = writeln!(
                md,
                "  - `{}`: {v:.1} {}, {:.1} {side}",
                c.name,
                s.unit,
                beyond.abs()
            );
        }
        for (below, text) in [(true, s.if_below), (false, s.if_above)] {
            if !out.iter().any(|o| (o.2 < 0.0) == below) {
                continue;
            }
            match advice.iter_mut().find(|(_, t)| *t == text) {
                Some((names, _)) => names.push(s.name),
                None => advice.push((vec![s.name], text)),
            }
        }
    }
    if advice.is_empty() {
        md.push_str("Every real clip lies within the simulated range of every statistic.\n");
        return;
    }
    md.push_str("\n## Recommendations\n\n");
    for (i, (names, text)) in advice.iter().enumerate() {
        let _ = writeln!(md, "{}. {}: {text}.", i + 1, names.join("; "));
    }
}
