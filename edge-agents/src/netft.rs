//! ATI Net F/T over RDT (shared/reference/hardware.md), sans-IO: request
//! encoding, record decoding, counts to N and N·m, the calibration XML, and
//! the batching of records into `WrenchBatch`es of one 16 ms hop with
//! sample-count acquisition times and gap accounting from `rdt_sequence`.

use pour_proto::v1::{Wrench, WrenchBatch};

/// The box's RDT port.
pub const RDT_PORT: u16 = 49152;
pub const RDT_HEADER: u16 = 0x1234;
/// Size of one RDT response record.
pub const RECORD_LEN: usize = 36;

/// RDT commands the agent sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u16)]
pub enum RdtCommand {
    Stop = 0x0000,
    StartRealTime = 0x0002,
    StartBuffered = 0x0003,
    ResetLatch = 0x0041,
    Bias = 0x0042,
}

impl RdtCommand {
    pub fn from_u16(v: u16) -> Option<Self> {
        Some(match v {
            0x0000 => Self::Stop,
            0x0002 => Self::StartRealTime,
            0x0003 => Self::StartBuffered,
            0x0041 => Self::ResetLatch,
            0x0042 => Self::Bias,
            _ => return None,
        })
    }
}

/// The 8-byte request: header, command, sample count (0 = unlimited).
pub fn request(cmd: RdtCommand, count: u32) -> [u8; 8] {
    let mut b = [0u8; 8];
    b[0..2].copy_from_slice(&RDT_HEADER.to_be_bytes());
    b[2..4].copy_from_slice(&(cmd as u16).to_be_bytes());
    b[4..8].copy_from_slice(&count.to_be_bytes());
    b
}

/// Parses a request (the emulator's side).
pub fn parse_request(b: &[u8]) -> Option<(RdtCommand, u32)> {
    if b.len() != 8 || u16::from_be_bytes([b[0], b[1]]) != RDT_HEADER {
        return None;
    }
    let cmd = RdtCommand::from_u16(u16::from_be_bytes([b[2], b[3]]))?;
    Some((cmd, u32::from_be_bytes([b[4], b[5], b[6], b[7]])))
}

/// One RDT response record.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Record {
    pub rdt_sequence: u32,
    pub ft_sequence: u32,
    pub status: u32,
    /// Fx, Fy, Fz, Tx, Ty, Tz in counts.
    pub counts: [i32; 6],
}

impl Record {
    pub fn encode(&self) -> [u8; RECORD_LEN] {
        let mut b = [0u8; RECORD_LEN];
        b[0..4].copy_from_slice(&self.rdt_sequence.to_be_bytes());
        b[4..8].copy_from_slice(&self.ft_sequence.to_be_bytes());
        b[8..12].copy_from_slice(&self.status.to_be_bytes());
        for (i, c) in self.counts.iter().enumerate() {
            b[12 + 4 * i..16 + 4 * i].copy_from_slice(&c.to_be_bytes());
        }
        b
    }

    pub fn decode(b: &[u8]) -> Result<Self, RdtError> {
        if b.len() != RECORD_LEN {
            return Err(RdtError::Length(b.len()));
        }
        let u = |i: usize| u32::from_be_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        let mut counts = [0i32; 6];
        for (k, c) in counts.iter_mut().enumerate() {
            *c = u(12 + 4 * k) as i32;
        }
        Ok(Self {
            rdt_sequence: u(0),
            ft_sequence: u(4),
            status: u(8),
            counts,
        })
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RdtError {
    #[error("RDT record of {0} bytes (expected 36)")]
    Length(usize),
    #[error("calibration XML has no <{0}> element")]
    MissingTag(&'static str),
    #[error("calibration XML <{tag}> is not a positive number: {value:?}")]
    BadValue { tag: &'static str, value: String },
}

/// Counts per unit, from configuration or the box's calibration XML.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    pub counts_per_force: f64,
    pub counts_per_torque: f64,
}

impl Default for Calibration {
    fn default() -> Self {
        Self {
            counts_per_force: 1_000_000.0,
            counts_per_torque: 1_000_000.0,
        }
    }
}

fn tag<'a>(xml: &'a str, name: &'static str) -> Result<&'a str, RdtError> {
    let open = format!("<{name}>");
    let close = format!("</{name}>");
    let start = xml.find(&open).ok_or(RdtError::MissingTag(name))? + open.len();
    let len = xml[start..]
        .find(&close)
        .ok_or(RdtError::MissingTag(name))?;
    Ok(xml[start..start + len].trim())
}

impl Calibration {
    /// Reads `cfgcpf` and `cfgcpt` from the box's `netftapi2.xml`.
    pub fn from_xml(xml: &str) -> Result<Self, RdtError> {
        let num = |name: &'static str| -> Result<f64, RdtError> {
            let v = tag(xml, name)?;
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && *x > 0.0)
                .ok_or_else(|| RdtError::BadValue {
                    tag: name,
                    value: v.to_owned(),
                })
        };
        Ok(Self {
            counts_per_force: num("cfgcpf")?,
            counts_per_torque: num("cfgcpt")?,
        })
    }

    pub fn to_wrench(&self, counts: &[i32; 6]) -> Wrench {
        let f = |c: i32| (f64::from(c) / self.counts_per_force) as f32;
        let t = |c: i32| (f64::from(c) / self.counts_per_torque) as f32;
        Wrench {
            force_x_n: f(counts[0]),
            force_y_n: f(counts[1]),
            force_z_n: f(counts[2]),
            torque_x_nm: t(counts[3]),
            torque_y_nm: t(counts[4]),
            torque_z_nm: t(counts[5]),
        }
    }

    /// Counts for a wrench (the emulator's side), rounded.
    pub fn to_counts(&self, w: &[f32; 6]) -> [i32; 6] {
        let mut c = [0i32; 6];
        for (i, v) in w.iter().enumerate() {
            let per = if i < 3 {
                self.counts_per_force
            } else {
                self.counts_per_torque
            };
            c[i] = (f64::from(*v) * per).round() as i32;
        }
        c
    }
}

/// Counters of the record stream.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct RdtStats {
    pub records: u64,
    pub malformed: u64,
    pub lost: u64,
    /// Records that went backwards or repeated (reordered or duplicated UDP).
    pub out_of_order: u64,
    pub faults: u64,
    /// Times the box's counter started again.
    pub restarts: u64,
}

/// A jump back of more than this many records is a restarted box, not reordering.
const RESTART_RECORDS: u64 = 500;

/// Records in, batches of `batch` samples out.
#[derive(Debug, Clone)]
pub struct Batcher {
    cal: Calibration,
    rate_hz: f64,
    batch: usize,
    /// (rdt_sequence, host time) of the first record: index 0.
    anchor: Option<(u32, i64)>,
    /// Index (records since the anchor) the next record should have.
    next_index: u64,
    pending: Vec<Wrench>,
    pending_first: u64,
    pending_lost: u32,
    status: u32,
    sequence: u64,
    pub stats: RdtStats,
}

impl Batcher {
    pub fn new(cal: Calibration, rate_hz: f64, batch: usize) -> Self {
        Self {
            cal,
            rate_hz,
            batch: batch.max(1),
            anchor: None,
            next_index: 0,
            pending: Vec::with_capacity(batch),
            pending_first: 0,
            pending_lost: 0,
            status: 0,
            sequence: 0,
            stats: RdtStats::default(),
        }
    }

    fn time_of(&self, index: u64) -> i64 {
        let t0 = self.anchor.map_or(0, |(_, t)| t);
        t0 + (index as f64 * 1e9 / self.rate_hz).round() as i64
    }

    fn flush(&mut self, out: &mut Vec<WrenchBatch>) {
        if self.pending.is_empty() {
            return;
        }
        out.push(WrenchBatch {
            samples: std::mem::take(&mut self.pending),
            sample_rate_hz: self.rate_hz as f32,
            first_sample_time_ns: self.time_of(self.pending_first),
            sequence: self.sequence,
            first_sample_index: self.pending_first,
            sensor_status: self.status,
            lost_samples: std::mem::take(&mut self.pending_lost),
        });
        self.sequence += 1;
        self.pending.reserve(self.batch);
    }

    /// One UDP datagram received at host time `recv_ns`.
    pub fn push(
        &mut self,
        datagram: &[u8],
        recv_ns: i64,
        out: &mut Vec<WrenchBatch>,
    ) -> Result<(), RdtError> {
        let rec = Record::decode(datagram).inspect_err(|_| self.stats.malformed += 1)?;
        let (seq0, _) = *self.anchor.get_or_insert((rec.rdt_sequence, recv_ns));
        let mut index = u64::from(rec.rdt_sequence.wrapping_sub(seq0));
        if index + RESTART_RECORDS < self.next_index
            || index > self.next_index + u64::from(u32::MAX / 2)
        {
            // The box restarted its counter (power cycle): the stream goes on
            // from here, re-anchored to this record's arrival.
            self.flush(out);
            let t0 = recv_ns - (self.next_index as f64 * 1e9 / self.rate_hz).round() as i64;
            self.anchor = Some((rec.rdt_sequence.wrapping_sub(self.next_index as u32), t0));
            self.stats.restarts += 1;
            index = self.next_index;
        }
        if index < self.next_index {
            self.stats.out_of_order += 1;
            return Ok(());
        }
        if index > self.next_index {
            // Lost records: the batch so far ends here, the next one says how
            // many were lost before it.
            self.flush(out);
            let lost = index - self.next_index;
            self.stats.lost += lost;
            self.pending_lost = self.pending_lost.saturating_add(lost as u32);
        }
        if self.pending.is_empty() {
            self.pending_first = index;
        }
        if rec.status != 0 {
            self.stats.faults += 1;
        }
        self.status = rec.status;
        self.pending.push(self.cal.to_wrench(&rec.counts));
        self.stats.records += 1;
        self.next_index = index + 1;
        if self.pending.len() >= self.batch {
            self.flush(out);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(seq: u32, fz: i32) -> [u8; RECORD_LEN] {
        Record {
            rdt_sequence: seq,
            ft_sequence: seq * 14,
            status: 0,
            counts: [0, 0, fz, 0, 0, 0],
        }
        .encode()
    }

    #[test]
    fn requests_and_records_round_trip_in_network_order() {
        let r = request(RdtCommand::StartRealTime, 0);
        assert_eq!(r, [0x12, 0x34, 0x00, 0x02, 0, 0, 0, 0]);
        assert_eq!(parse_request(&r), Some((RdtCommand::StartRealTime, 0)));
        let record = Record {
            rdt_sequence: 7,
            ft_sequence: 99,
            status: 0x8000_0000,
            counts: [1, -2, 3, -4, 5, -6],
        };
        assert_eq!(Record::decode(&record.encode()).unwrap(), record);
        assert_eq!(Record::decode(&[0; 35]), Err(RdtError::Length(35)));
    }

    #[test]
    fn calibration_comes_from_the_xml_and_bad_xml_names_the_tag() {
        let xml = "<netft><cfgcpf>1000000</cfgcpf><cfgcpt>2000000</cfgcpt></netft>";
        let cal = Calibration::from_xml(xml).unwrap();
        assert_eq!(cal.counts_per_torque, 2e6);
        let w = cal.to_wrench(&[1_500_000, 0, -9_810_000, 1_000_000, 0, 0]);
        assert_eq!((w.force_x_n, w.force_z_n, w.torque_x_nm), (1.5, -9.81, 0.5));
        assert_eq!(
            Calibration::from_xml("<netft></netft>"),
            Err(RdtError::MissingTag("cfgcpf"))
        );
        assert!(matches!(
            Calibration::from_xml("<cfgcpf>abc</cfgcpf><cfgcpt>1</cfgcpt>"),
            Err(RdtError::BadValue { tag: "cfgcpf", .. })
        ));
    }

    #[test]
    fn records_become_hop_batches_and_gaps_are_counted() {
        let mut b = Batcher::new(Calibration::default(), 500.0, 8);
        let mut out = Vec::new();
        let t0 = 1_000_000_000;
        for seq in 100..116 {
            b.push(&rec(seq, seq as i32 * 1000), t0, &mut out).unwrap();
        }
        assert_eq!(out.len(), 2);
        assert_eq!(out[1].first_sample_index, 8);
        assert_eq!(out[1].first_sample_time_ns, t0 + 16_000_000);
        assert_eq!(out[1].samples[0].force_z_n, 0.108);
        // Records 116-118 lost: the next batch says so and keeps its index.
        for seq in 119..127 {
            b.push(&rec(seq, 0), t0, &mut out).unwrap();
        }
        assert_eq!(out.len(), 3);
        assert_eq!(out[2].lost_samples, 3);
        assert_eq!(out[2].first_sample_index, 19);
        assert_eq!(b.stats.lost, 3);
        // A repeated record and a short datagram are counted, not fatal.
        b.push(&rec(120, 0), t0, &mut out).unwrap();
        assert_eq!(b.stats.out_of_order, 1);
        assert!(b.push(&[0u8; 12], t0, &mut out).is_err());
        assert_eq!(b.stats.malformed, 1);
        // The box power-cycles: its counter starts at 1 again, the stream goes on.
        for seq in 1..9 {
            b.push(&rec(seq, 0), t0 + 5_000_000_000, &mut out).unwrap();
        }
        assert_eq!(b.stats.restarts, 1);
        let last = out.last().unwrap();
        assert_eq!(last.first_sample_index, 27);
        assert_eq!(last.first_sample_time_ns, t0 + 5_000_000_000);
    }
}
