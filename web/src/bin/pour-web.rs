//! `pour-web`: the gateway and dashboard of one site.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use pour_web::api::{AppState, HttpConfig, router};
use pour_web::auth::{Auth, RateLimiter, hash_token};
use pour_web::foxglove::{Listen, parse_listen};
use pour_web::link::Link;
use pour_web::serve::{ConnectionLimits, serve};
use pour_zenoh::ZenohArgs;

#[derive(Parser, Debug)]
#[command(
    version,
    about = "Web gateway: REST and live streams of every cell of a site, and the operator dashboard"
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    zenoh: ZenohArgs,
    /// Site to show.
    #[arg(long, default_value = "lab")]
    site: String,
    /// HTTP address.
    #[arg(long, default_value = "127.0.0.1:8080")]
    http: SocketAddr,
    /// Tokens file (JSON: {"open_read": true, "tokens": [{"name", "role", "hash"}]});
    /// without it every call is open (fine on loopback only).
    #[arg(long)]
    tokens: Option<PathBuf>,
    /// Origins allowed to call the API from a browser (repeatable).
    #[arg(long)]
    cors: Vec<String>,
    /// Live event streams served at once; more are answered 503.
    #[arg(long, default_value_t = 256)]
    max_streams: usize,
    /// Seconds a client has to send a request's head, also when idle
    /// between requests (slowloris).
    #[arg(long, default_value_t = 10.0, value_parser = positive_seconds)]
    header_timeout_s: f64,
    /// Connections served at once; more are closed at accept.
    #[arg(long, default_value_t = 1024)]
    max_connections: usize,
    /// Directory of the dashboard's files.
    #[arg(long, default_value = "web/ui")]
    ui: PathBuf,
    /// Mutating calls per second per token (burst 10).
    #[arg(long, default_value_t = 5.0)]
    rate: f64,
    /// Foxglove WebSocket address, or `off`. Without the flag,
    /// 127.0.0.1:8765 is tried and skipped with a warning when taken. No
    /// authentication: keep it on loopback (docs/foxglove.md).
    #[arg(long, value_name = "ADDR|off", value_parser = parse_listen)]
    foxglove: Option<Listen>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Prints the argon2 hash of a token, for the tokens file.
    HashToken { token: String },
}

fn positive_seconds(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v <= 3600.0 => Ok(v),
        _ => Err(format!("{s:?}: seconds, more than 0 and at most 3600")),
    }
}

#[tokio::main(flavor = "multi_thread")]
async fn main() -> Result<()> {
    // A Foxglove client's every malformed message is an ERROR line of the
    // foxglove crate (and a status sent back to it): off, lest a client
    // fill the log; RUST_LOG brings them back.
    pour_zenoh::init_logging(
        "info,zenoh=warn,tower_http=info,foxglove::websocket::connected_client=off",
    );
    let cli = Cli::parse();
    if let Some(Command::HashToken { token }) = &cli.command {
        println!("{}", hash_token(token).map_err(anyhow::Error::msg)?);
        return Ok(());
    }
    pour_proto::keys::validate_id(pour_proto::keys::IdKind::Site, &cli.site)?;
    let auth = match &cli.tokens {
        Some(p) => Auth::from_file(p)?,
        None => {
            if !cli.http.ip().is_loopback() {
                tracing::warn!(
                    "no --tokens: every call is open to anyone who can reach {}",
                    cli.http
                );
            }
            Auth::open()
        }
    };
    let session = pour_zenoh::open(&cli.zenoh).await?;
    let link = Link::start(session.clone(), &cli.site).await?;
    let _foxglove =
        pour_web::foxglove::start_as(cli.foxglove.unwrap_or_default(), session, &cli.site).await?;
    let state = Arc::new(AppState {
        link,
        auth,
        limiter: RateLimiter::new(10, cli.rate),
    });
    let http = HttpConfig {
        cors_origins: cli.cors.clone(),
        ui_dir: Some(cli.ui.clone()),
        max_streams: cli.max_streams,
    };
    let app = router(state, &http);
    let listener = tokio::net::TcpListener::bind(cli.http)
        .await
        .with_context(|| format!("binding {}", cli.http))?;
    tracing::info!("dashboard at http://{}/", cli.http);
    let limits = ConnectionLimits {
        header_timeout: std::time::Duration::from_secs_f64(cli.header_timeout_s),
        max_connections: cli.max_connections,
    };
    serve(listener, app, limits, async {
        let _ = tokio::signal::ctrl_c().await;
    })
    .await;
    Ok(())
}
