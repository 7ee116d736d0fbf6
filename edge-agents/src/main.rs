//! `pour-edge`: the agents of a robot cell. See `pour-edge --help`.
//!
//! One subcommand per agent; each agent's module owns its flags, turns them
//! into its configuration and runs until Ctrl-C ([`pour_edge::shutdown`]).

use anyhow::Result;
use clap::{Parser, Subcommand};
use pour_edge::args::KeygenArgs;
use pour_edge::load::LoadArgs;
use pour_edge::mic_agent::MicArgs;
use pour_edge::netft_agent::NetFtArgs;
use pour_edge::record_agent::RecordArgs;
use pour_edge::replay_agent::ReplayArgs;
use pour_edge::robot_agent::RobotArgs;
use pour_edge::scale_agent::ScaleArgs;
use pour_edge::sim_agent::SimArgs;

#[derive(Parser, Debug)]
#[command(
    version,
    about = "Agents of a robot cell: they publish audio, F/T and scale samples over Zenoh and execute pour commands"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Simulated cells in real time: audio, F/T, scale and ground truth from
    /// the physics simulator; the robot obeys the pour commands on each
    /// cell's `cmd` key and stops by itself 250 ms after the last heartbeat.
    Sim(SimArgs),
    /// Robot bridge for a Universal Robots arm: executes the cell's pour
    /// commands as URScript on the secondary interface (TCP 30002); stops the
    /// arm 250 ms after the last heartbeat, and every speedj expires on the
    /// controller by itself.
    Robot(RobotArgs),
    /// ATI Net F/T box: its RDT stream (UDP) as the cell's F/T key, in
    /// batches of 8 samples at 500 Hz; restarts the stream when the box goes
    /// quiet; counts lost and malformed records.
    Netft(NetFtArgs),
    /// Serial bench scale: one ASCII line per reading (e.g. "ST,GS,+  123.4 g")
    /// as the cell's scale key; survives garbage, partial lines and unplugging.
    Scale(ScaleArgs),
    /// Microphone (ALSA through cpal): mono 16 kHz frames of one hop on the
    /// cell's audio key, timed by sample count; reconnects when unplugged.
    Mic(MicArgs),
    /// Records a site's pour.v1 streams (or some cells') into rotating MCAP
    /// files: protobuf schemas embedded (Foxglove opens them), chunks
    /// flushed every second so a killed recorder loses at most the last
    /// second (read such a file with `pour_recording::Recording::recover`).
    Record(RecordArgs),
    /// Plays a recording (`pour-edge record`, or a dataset pour) back onto
    /// Zenoh in real time, every cell it holds, timestamps rebased to now
    /// with sample indices and sequences continuous: to the inference
    /// service and the dashboard it is a live cell. Files cut short by a
    /// crash are read up to where they end.
    Replay(ReplayArgs),
    /// Many live cells replayed from a few pours, to load an inference service
    /// (capacity and latency measurements). Cells are named `{prefix}-0000`...
    Load(LoadArgs),
    /// Writes a fresh random command key per cell into a new file of mode
    /// 0600: the inference workers sign each pour command with its cell's
    /// key and the cell's robot bridge obeys only those (docs/safety.md).
    Keygen(KeygenArgs),
}

#[tokio::main(flavor = "multi_thread")]
async fn main() -> Result<()> {
    pour_zenoh::init_logging("info,zenoh=warn");
    match Cli::parse().command {
        Command::Sim(args) => args.execute().await,
        Command::Robot(args) => args.execute().await,
        Command::Netft(args) => args.execute().await,
        Command::Scale(args) => args.execute().await,
        Command::Mic(args) => args.execute().await,
        Command::Record(args) => args.execute().await,
        Command::Replay(args) => args.execute().await,
        Command::Load(args) => args.execute().await,
        Command::Keygen(args) => args.execute(),
    }
}
