//! A Universal Robots secondary-interface emulator: accepts TCP connections
//! and records every URScript line it receives with its arrival time.

use std::sync::{Arc, Mutex};

use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::net::TcpListener;

/// One received line and when it arrived (ns since the epoch).
#[derive(Debug, Clone, PartialEq)]
pub struct Received {
    pub time_ns: i64,
    pub line: String,
}

/// A running emulator; dropping it stops accepting.
#[derive(Debug)]
pub struct UrEmulator {
    pub addr: std::net::SocketAddr,
    pub received: Arc<Mutex<Vec<Received>>>,
    task: tokio::task::JoinHandle<()>,
}

impl Drop for UrEmulator {
    fn drop(&mut self) {
        self.task.abort();
    }
}

impl UrEmulator {
    /// Listens on `127.0.0.1` at an OS-chosen port.
    pub async fn start() -> std::io::Result<Self> {
        let listener = TcpListener::bind("127.0.0.1:0").await?;
        let addr = listener.local_addr()?;
        let received: Arc<Mutex<Vec<Received>>> = Arc::default();
        let rec = received.clone();
        let task = tokio::spawn(async move {
            while let Ok((sock, _)) = listener.accept().await {
                let rec = rec.clone();
                tokio::spawn(async move {
                    let mut lines = BufReader::new(sock).lines();
                    while let Ok(Some(line)) = lines.next_line().await {
                        if let Ok(mut r) = rec.lock() {
                            r.push(Received {
                                time_ns: pour_zenoh::now_ns(),
                                line,
                            });
                        }
                    }
                });
            }
        });
        Ok(Self {
            addr,
            received,
            task,
        })
    }

    pub fn lines(&self) -> Vec<Received> {
        self.received.lock().map(|r| r.clone()).unwrap_or_default()
    }
}
