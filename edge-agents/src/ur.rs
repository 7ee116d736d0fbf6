//! Universal Robots adapter: the bridge's motions as URScript lines on the
//! secondary client interface (TCP 30002, shared/reference/hardware.md).
//!
//! START and every accepted heartbeat send `speedj` with a short time limit
//! `t`, so the robot controller itself stops the tilt when lines stop
//! arriving (a controller-side deadman, independent of this process); STOP
//! sends `stopj`. The script text is made by pure functions; [`UrLink`] is the
//! thin TCP shell with a reconnect loop.

use std::time::Duration;

use tokio::io::AsyncWriteExt;
use tokio::net::TcpStream;

/// How the robot tilts the bottle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UrMotion {
    /// Joint index that tilts the bottle (5: wrist 3).
    pub joint: usize,
    /// Tilt speed while pouring, rad/s.
    pub speed_rad_s: f64,
    /// Joint acceleration, rad/s².
    pub accel_rad_s2: f64,
    /// Time limit of each `speedj`, s: the controller stops after it unless
    /// renewed.
    pub hold_s: f64,
    /// Deceleration of `stopj`, rad/s².
    pub stop_decel_rad_s2: f64,
}

impl Default for UrMotion {
    fn default() -> Self {
        Self {
            joint: 5,
            speed_rad_s: 0.15,
            accel_rad_s2: 0.5,
            hold_s: 0.25,
            stop_decel_rad_s2: 2.0,
        }
    }
}

impl UrMotion {
    /// `speedj([0, 0, 0, 0, 0, w], a, t)` with the tilt speed on `joint`.
    pub fn speedj(&self) -> String {
        let speeds: Vec<String> = (0..6)
            .map(|j| {
                if j == self.joint {
                    format!("{:.4}", self.speed_rad_s)
                } else {
                    "0.0".into()
                }
            })
            .collect();
        format!(
            "speedj([{}], {:.3}, {:.3})\n",
            speeds.join(", "),
            self.accel_rad_s2,
            self.hold_s
        )
    }

    pub fn stopj(&self) -> String {
        format!("stopj({:.3})\n", self.stop_decel_rad_s2)
    }
}

/// A TCP connection to the robot's secondary interface that reconnects.
#[derive(Debug)]
pub struct UrLink {
    addr: String,
    stream: Option<TcpStream>,
    pub sent: u64,
    pub failures: u64,
}

impl UrLink {
    pub fn new(addr: impl Into<String>) -> Self {
        Self {
            addr: addr.into(),
            stream: None,
            sent: 0,
            failures: 0,
        }
    }

    /// Connects if not connected (one attempt, bounded by a timeout).
    pub async fn ensure_connected(&mut self) -> Result<(), String> {
        if self.stream.is_some() {
            return Ok(());
        }
        let connect = TcpStream::connect(&self.addr);
        match tokio::time::timeout(Duration::from_millis(500), connect).await {
            Ok(Ok(s)) => {
                let _ = s.set_nodelay(true);
                tracing::info!(addr = %self.addr, "connected to the robot");
                self.stream = Some(s);
                Ok(())
            }
            Ok(Err(e)) => Err(format!("connecting to the robot at {}: {e}", self.addr)),
            Err(_) => Err(format!(
                "connecting to the robot at {}: timed out",
                self.addr
            )),
        }
    }

    /// Sends one script line; on failure the link is dropped (and retried
    /// by the next send).
    pub async fn send(&mut self, script: &str) -> Result<(), String> {
        self.ensure_connected()
            .await
            .inspect_err(|_| self.failures += 1)?;
        let Some(s) = self.stream.as_mut() else {
            return Err("not connected".into());
        };
        match s.write_all(script.as_bytes()).await {
            Ok(()) => {
                self.sent += 1;
                Ok(())
            }
            Err(e) => {
                self.failures += 1;
                self.stream = None;
                Err(format!("sending to the robot at {}: {e}", self.addr))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scripts_are_urscript_statements() {
        let m = UrMotion::default();
        assert_eq!(
            m.speedj(),
            "speedj([0.0, 0.0, 0.0, 0.0, 0.0, 0.1500], 0.500, 0.250)\n"
        );
        assert_eq!(m.stopj(), "stopj(2.000)\n");
    }
}
