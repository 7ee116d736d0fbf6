//! The Prometheus-text endpoint: `GET /metrics` answers the latest
//! [`ServiceSnapshot`] in the text exposition format. A plain HTTP/1.1
//! responder on tokio, so the service needs no web framework of its own.

use std::sync::{Arc, Mutex};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpListener;

use crate::stats::ServiceSnapshot;

/// Serves `snapshot` on `listener` until the task is dropped.
pub async fn serve(listener: TcpListener, snapshot: Arc<Mutex<ServiceSnapshot>>) {
    loop {
        let Ok((mut sock, _)) = listener.accept().await else {
            continue;
        };
        let snapshot = snapshot.clone();
        tokio::spawn(async move {
            let mut buf = [0u8; 2048];
            let n = sock.read(&mut buf).await.unwrap_or(0);
            let request = String::from_utf8_lossy(&buf[..n]);
            let path = request.split_whitespace().nth(1).unwrap_or("");
            let (status, body) = if path == "/metrics" || path == "/" {
                let body = snapshot.lock().map(|s| s.prometheus()).unwrap_or_default();
                ("200 OK", body)
            } else {
                ("404 Not Found", "only /metrics is served here\n".to_owned())
            };
            let head = format!(
                "HTTP/1.1 {status}\r\ncontent-type: text/plain; version=0.0.4\r\ncontent-length: {}\r\nconnection: close\r\n\r\n",
                body.len()
            );
            let _ = sock.write_all(head.as_bytes()).await;
            let _ = sock.write_all(body.as_bytes()).await;
        });
    }
}
