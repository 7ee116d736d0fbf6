//! A Zenoh router from the workspace's own `zenoh`: the same routing code as
//! `zenohd` at the version the binaries link, started from the same JSON5
//! files (`-c deploy/zenoh/site-router.json5`), without a second build of
//! zenoh. Tests and laptops use it; `make cluster` and deployments keep
//! `zenohd` (plugins, admin REST).

use clap::Parser;
use pour_zenoh::ZenohArgs;

/// Runs a Zenoh router until Ctrl-C or SIGTERM.
#[derive(Parser, Debug)]
#[command(name = "pour-router", version)]
struct Args {
    #[command(flatten)]
    zenoh: ZenohArgs,
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    pour_zenoh::init_logging("warn");
    let mut args = Args::parse().zenoh;
    // A config file that names no mode, or no file at all: a router still.
    let named = args.to_config()?.get_json("mode").ok();
    if args.mode.is_none() && named.is_none_or(|m| m == "null") {
        args.mode = Some("router".into());
    }
    let session = pour_zenoh::open(&args).await?;
    eprintln!(
        "pour-router {} serving as zid {}",
        env!("CARGO_PKG_VERSION"),
        session.zid()
    );
    shutdown_signal().await?;
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("closing: {e}"))?;
    Ok(())
}

async fn shutdown_signal() -> std::io::Result<()> {
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    tokio::select! {
        r = tokio::signal::ctrl_c() => r,
        _ = term.recv() => Ok(()),
    }
}
