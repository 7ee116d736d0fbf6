//! A Net F/T box on loopback: RDT over UDP (start with a sample count or
//! unlimited, stop, bias) streaming the wrenches it is fed at its rate, and
//! the calibration XML (`/netftapi2.xml`) over HTTP. It can lose records on
//! purpose and send garbage, so the agent's accounting can be checked.

use std::collections::{HashSet, VecDeque};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, UdpSocket};

use crate::netft::{Calibration, RdtCommand, Record, parse_request};

/// What the emulated box streams and how it misbehaves.
#[derive(Debug, Default)]
pub struct Feed {
    /// Wrenches still to stream (N, N·m); the last one repeats when empty.
    pub samples: VecDeque<[f32; 6]>,
    last: [f32; 6],
    bias: [f32; 6],
    /// rdt_sequence values to skip (counted but never sent).
    pub lose: HashSet<u32>,
    /// Send one malformed datagram before the next record.
    pub garbage: bool,
    /// Every record sent: (rdt_sequence, counts).
    pub sent: Vec<(u32, [i32; 6])>,
    /// Requests received that were not valid RDT requests.
    pub bad_requests: u64,
}

impl Feed {
    fn next(&mut self) -> [f32; 6] {
        if let Some(s) = self.samples.pop_front() {
            self.last = s;
        }
        let mut v = self.last;
        for (x, b) in v.iter_mut().zip(self.bias) {
            *x -= b;
        }
        v
    }
}

/// Who asked for records, and how many are left (`None`: unlimited).
type Streaming = (SocketAddr, Option<u32>);

#[derive(Debug)]
pub struct NetFtEmulator {
    pub rdt_addr: SocketAddr,
    pub http_addr: SocketAddr,
    pub feed: Arc<Mutex<Feed>>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Drop for NetFtEmulator {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

/// The XML a real box serves, with the fields the agent reads.
pub fn calibration_xml(cal: &Calibration, rate_hz: f64) -> String {
    format!(
        "<?xml version=\"1.0\"?>\n<netft>\n<setcflgs>0</setcflgs>\n<cfgcpf>{}</cfgcpf>\n<cfgcpt>{}</cfgcpt>\n<scfgfu>N</scfgfu>\n<scfgtu>Nm</scfgtu>\n<comrdtrate>{}</comrdtrate>\n</netft>\n",
        cal.counts_per_force, cal.counts_per_torque, rate_hz
    )
}

impl NetFtEmulator {
    pub async fn start(cal: Calibration, rate_hz: f64) -> std::io::Result<Self> {
        let udp = Arc::new(UdpSocket::bind("127.0.0.1:0").await?);
        let rdt_addr = udp.local_addr()?;
        let http = TcpListener::bind("127.0.0.1:0").await?;
        let http_addr = http.local_addr()?;
        let feed: Arc<Mutex<Feed>> = Arc::default();
        let streaming: Arc<Mutex<Option<Streaming>>> = Arc::default();

        let commands = {
            let (udp, feed, streaming) = (udp.clone(), feed.clone(), streaming.clone());
            tokio::spawn(async move {
                let mut buf = [0u8; 64];
                while let Ok((n, peer)) = udp.recv_from(&mut buf).await {
                    let Some((cmd, count)) = parse_request(&buf[..n]) else {
                        if let Ok(mut f) = feed.lock() {
                            f.bad_requests += 1;
                        }
                        continue;
                    };
                    let Ok(mut s) = streaming.lock() else { return };
                    match cmd {
                        RdtCommand::StartRealTime | RdtCommand::StartBuffered => {
                            *s = Some((peer, (count > 0).then_some(count)));
                        }
                        RdtCommand::Stop => *s = None,
                        RdtCommand::Bias => {
                            if let Ok(mut f) = feed.lock() {
                                f.bias = f.last;
                            }
                        }
                        RdtCommand::ResetLatch => {}
                    }
                }
            })
        };
        let stream = {
            let (udp, feed, streaming) = (udp.clone(), feed.clone(), streaming.clone());
            tokio::spawn(async move {
                let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / rate_hz));
                let mut seq: u32 = 1;
                let mut ft_seq: u32 = 0;
                loop {
                    tick.tick().await;
                    let target = match streaming.lock() {
                        Ok(mut s) => match s.as_mut() {
                            Some((peer, left)) => {
                                let peer = *peer;
                                if let Some(n) = left {
                                    *n -= 1;
                                    if *n == 0 {
                                        *s = None;
                                    }
                                }
                                Some(peer)
                            }
                            None => None,
                        },
                        Err(_) => return,
                    };
                    let Some(peer) = target else { continue };
                    let (datagrams, this_seq) = {
                        let Ok(mut f) = feed.lock() else { return };
                        let counts = cal.to_counts(&f.next());
                        let mut d = Vec::new();
                        if std::mem::take(&mut f.garbage) {
                            d.push(vec![0xde, 0xad, 0xbe, 0xef]);
                        }
                        let lost = f.lose.contains(&seq);
                        if !lost {
                            f.sent.push((seq, counts));
                            let r = Record {
                                rdt_sequence: seq,
                                ft_sequence: ft_seq,
                                status: 0,
                                counts,
                            };
                            d.push(r.encode().to_vec());
                        }
                        (d, seq)
                    };
                    for d in datagrams {
                        let _ = udp.send_to(&d, peer).await;
                    }
                    seq = this_seq.wrapping_add(1);
                    ft_seq = ft_seq.wrapping_add(14);
                }
            })
        };
        let web = {
            let xml = calibration_xml(&cal, rate_hz);
            tokio::spawn(async move {
                while let Ok((mut sock, _)) = http.accept().await {
                    let xml = xml.clone();
                    tokio::spawn(async move {
                        let mut buf = [0u8; 1024];
                        let n = sock.read(&mut buf).await.unwrap_or(0);
                        let req = String::from_utf8_lossy(&buf[..n]);
                        let ok = req.starts_with("GET /netftapi2.xml");
                        let (status, body) = if ok {
                            ("200 OK", xml)
                        } else {
                            ("404 Not Found", String::new())
                        };
                        let head = format!(
                            "HTTP/1.1 {status}\r\ncontent-type: text/xml\r\ncontent-length: {}\r\nconnection: close\r\n\r\n",
                            body.len()
                        );
                        let _ = sock.write_all(head.as_bytes()).await;
                        let _ = sock.write_all(body.as_bytes()).await;
                    });
                }
            })
        };
        Ok(Self {
            rdt_addr,
            http_addr,
            feed,
            tasks: vec![commands, stream, web],
        })
    }

    /// Queues wrenches to stream.
    pub fn feed(&self, samples: impl IntoIterator<Item = [f32; 6]>) {
        if let Ok(mut f) = self.feed.lock() {
            f.samples.extend(samples);
        }
    }
}
