//! The robot bridge's core: pour commands in, motion orders out, and the
//! deadman that stops a moving robot when commands stop arriving. Sans-IO:
//! time is an argument; the adapters (simulated robot, Universal Robots)
//! only carry out the [`Motion`]s.
//!
//! Rules (docs/wire.md and docs/safety.md, `PourCommand`):
//! - With a command key, a command without the cell's MAC
//!   (`pour_proto::auth`) is refused, whatever it asks.
//! - START begins the motion; HEARTBEAT keeps it alive; STOP and ABORT end it
//!   (always obeyed, however late).
//! - A START or HEARTBEAT without a deadline, or that arrives after it, is
//!   refused; a deadline further ahead than `max_deadline_ns` counts from
//!   arrival as that much.
//! - While moving, the robot stops by itself when no START or HEARTBEAT has
//!   been accepted for `deadman` (250 ms) or its last deadline has passed.
//! - A command whose sequence is not newer than the last one from the same
//!   issuer is a replay, a duplicate or reordered, and is refused.
//! - After a change of motion and after every accepted STOP or ABORT, a
//!   [`RobotState`] report is due: the acknowledgement a service repeats its
//!   stop until.

use std::collections::HashMap;

use pour_proto::auth::{self, CommandKey};
use pour_proto::keys::CellId;
use pour_proto::v1::{CommandKind, PourCommand, RobotState};

/// Issuers whose last sequence the bridge remembers (the oldest is forgotten).
const ISSUERS_KEPT: usize = 32;

/// What the adapter must do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Motion {
    /// Begin the pouring motion.
    Start,
    /// Decelerate and return upright.
    Stop,
}

/// Why a motion was ordered (for logs and status).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reason {
    Commanded,
    /// No heartbeat within the deadman time.
    Deadman,
    /// The last command's deadline passed.
    Deadline,
}

/// Whose commands the bridge obeys.
#[derive(Debug, Clone, Default)]
pub enum CommandAuth {
    /// Only those with the MAC of this cell's key.
    Key { cell: CellId, key: CommandKey },
    /// Any well-formed command: a simulated cell, or `--insecure-lab`.
    #[default]
    Open,
}

impl CommandAuth {
    /// The rule for `cell` given the site's keys (`None`: `--insecure-lab`).
    pub fn for_cell(
        ring: Option<&pour_proto::auth::Keyring>,
        cell: &CellId,
    ) -> anyhow::Result<Self> {
        let Some(ring) = ring else {
            return Ok(Self::Open);
        };
        let key = ring
            .get(cell)
            .ok_or_else(|| anyhow::anyhow!("the command keys hold no key for {cell}"))?;
        Ok(Self::Key {
            cell: cell.clone(),
            key: key.clone(),
        })
    }
}

#[derive(Debug, Clone)]
pub struct BridgeConfig {
    pub deadman_ns: i64,
    /// The furthest ahead of its arrival a command's deadline may reach.
    pub max_deadline_ns: i64,
    pub auth: CommandAuth,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        Self {
            deadman_ns: 250_000_000,
            max_deadline_ns: 1_000_000_000,
            auth: CommandAuth::Open,
        }
    }
}

/// Counters of what the bridge refused or did by itself.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct BridgeStats {
    pub accepted: u64,
    /// A START or HEARTBEAT without a deadline, or after it.
    pub late: u64,
    /// A sequence not newer than its issuer's last (replayed or reordered).
    pub stale: u64,
    pub unknown: u64,
    /// No MAC, or not the cell's.
    pub unauthenticated: u64,
    pub deadman_stops: u64,
}

/// Why a command was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    Unauthenticated,
    Stale,
    Late,
    Unknown,
}

#[derive(Debug, Clone)]
pub struct Bridge {
    cfg: BridgeConfig,
    moving: bool,
    last_alive_ns: i64,
    deadline_ns: i64,
    /// Each issuer's last sequence, and when it was last heard.
    sequences: HashMap<String, (u64, i64)>,
    last: Option<PourCommand>,
    /// The last refusal, for the shell's log.
    pub refused: Option<Refusal>,
    report_due: bool,
    reports: u64,
    pub stats: BridgeStats,
}

impl Bridge {
    pub fn new(cfg: BridgeConfig) -> Self {
        Self {
            cfg,
            moving: false,
            last_alive_ns: 0,
            deadline_ns: 0,
            sequences: HashMap::new(),
            last: None,
            refused: None,
            report_due: false,
            reports: 0,
            stats: BridgeStats::default(),
        }
    }

    /// The robot is (as far as the bridge knows) executing a pour motion.
    pub fn moving(&self) -> bool {
        self.moving
    }

    fn refuse(&mut self, why: Refusal) -> Option<(Motion, Reason)> {
        let counter = match why {
            Refusal::Unauthenticated => &mut self.stats.unauthenticated,
            Refusal::Stale => &mut self.stats.stale,
            Refusal::Late => &mut self.stats.late,
            Refusal::Unknown => &mut self.stats.unknown,
        };
        *counter += 1;
        self.refused = Some(why);
        None
    }

    /// The checks every command passes before it may act.
    fn admissible(&self, cmd: &PourCommand, kind: CommandKind, now_ns: i64) -> Option<Refusal> {
        if let CommandAuth::Key { cell, key } = &self.cfg.auth
            && auth::verify(cmd, cell, key).is_err()
        {
            return Some(Refusal::Unauthenticated);
        }
        if let Some((seq, _)) = self.sequences.get(&cmd.issuer)
            && cmd.sequence <= *seq
        {
            return Some(Refusal::Stale);
        }
        match kind {
            CommandKind::Unspecified => Some(Refusal::Unknown),
            CommandKind::Start | CommandKind::Heartbeat
                if cmd.deadline_ns <= 0 || now_ns > cmd.deadline_ns =>
            {
                Some(Refusal::Late)
            }
            _ => None,
        }
    }

    fn remember(&mut self, cmd: &PourCommand, now_ns: i64) {
        if self.sequences.len() >= ISSUERS_KEPT && !self.sequences.contains_key(&cmd.issuer) {
            let oldest = self.sequences.iter().min_by_key(|(_, (_, t))| *t);
            if let Some(oldest) = oldest.map(|(issuer, _)| issuer.clone()) {
                self.sequences.remove(&oldest);
            }
        }
        self.sequences
            .insert(cmd.issuer.clone(), (cmd.sequence, now_ns));
        let mut last = cmd.clone();
        last.mac.clear();
        self.last = Some(last);
    }

    /// Handles one command received at `now_ns`.
    pub fn on_command(&mut self, cmd: &PourCommand, now_ns: i64) -> Option<(Motion, Reason)> {
        let kind = CommandKind::try_from(cmd.kind).unwrap_or(CommandKind::Unspecified);
        if let Some(why) = self.admissible(cmd, kind, now_ns) {
            return self.refuse(why);
        }
        self.refused = None;
        self.stats.accepted += 1;
        self.remember(cmd, now_ns);
        let deadline = cmd.deadline_ns.min(now_ns + self.cfg.max_deadline_ns);
        match kind {
            CommandKind::Start => {
                self.last_alive_ns = now_ns;
                self.deadline_ns = deadline;
                if self.moving {
                    None
                } else {
                    self.moving = true;
                    self.report_due = true;
                    Some((Motion::Start, Reason::Commanded))
                }
            }
            CommandKind::Heartbeat => {
                if self.moving {
                    self.last_alive_ns = now_ns;
                    self.deadline_ns = deadline;
                }
                None
            }
            _ => {
                // Acknowledged even when already still: the sender stops repeating.
                self.report_due = true;
                self.halt(Reason::Commanded)
            }
        }
    }

    fn halt(&mut self, reason: Reason) -> Option<(Motion, Reason)> {
        if !self.moving {
            return None;
        }
        self.moving = false;
        self.report_due = true;
        if reason != Reason::Commanded {
            self.stats.deadman_stops += 1;
        }
        Some((Motion::Stop, reason))
    }

    /// Checks the deadman; call every few ms.
    pub fn tick(&mut self, now_ns: i64) -> Option<(Motion, Reason)> {
        if !self.moving {
            return None;
        }
        if now_ns - self.last_alive_ns > self.cfg.deadman_ns {
            return self.halt(Reason::Deadman);
        }
        if now_ns > self.deadline_ns {
            return self.halt(Reason::Deadline);
        }
        None
    }

    /// The adapter finished the motion on its own (the robot is upright).
    pub fn motion_ended(&mut self) {
        if self.moving {
            self.report_due = true;
        }
        self.moving = false;
    }

    /// A [`RobotState`] report if one is due (a change of motion, an
    /// acknowledged stop) or `periodic` asks for one anyway.
    pub fn report(&mut self, now_ns: i64, periodic: bool) -> Option<RobotState> {
        if !(self.report_due || periodic) {
            return None;
        }
        self.report_due = false;
        self.reports += 1;
        let last = self.last.clone().unwrap_or_default();
        Some(RobotState {
            moving: self.moving,
            time_ns: now_ns,
            pour_id: last.pour_id,
            last_kind: last.kind,
            last_sequence: last.sequence,
            last_issuer: last.issuer,
            refused_unauthenticated: self.stats.unauthenticated,
            refused_replayed: self.stats.stale,
            refused_late: self.stats.late,
            deadman_stops: self.stats.deadman_stops,
            sequence: self.reports,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    /// A command issued at `issued` with a deadline `deadline_ms` later (0: none).
    fn cmd(kind: CommandKind, seq: u64, issued: i64, deadline_ms: i64) -> PourCommand {
        PourCommand {
            kind: kind as i32,
            pour_id: 1,
            issued_time_ns: issued,
            deadline_ns: if deadline_ms > 0 {
                issued + deadline_ms * MS
            } else {
                0
            },
            sequence: seq,
            issuer: "w0".into(),
            mac: Vec::new(),
        }
    }

    fn keyed() -> (Bridge, CellId, CommandKey) {
        let cell = CellId::new("lab", "c1").unwrap();
        let key = CommandKey::generate().unwrap();
        let auth = CommandAuth::Key {
            cell: cell.clone(),
            key: key.clone(),
        };
        let b = Bridge::new(BridgeConfig {
            auth,
            ..BridgeConfig::default()
        });
        (b, cell, key)
    }

    #[test]
    fn heartbeats_keep_it_moving_and_silence_stops_it_within_the_deadman() {
        let mut b = Bridge::new(BridgeConfig::default());
        assert_eq!(
            b.on_command(&cmd(CommandKind::Start, 1, 0, 250), 0),
            Some((Motion::Start, Reason::Commanded))
        );
        let mut t = 0;
        for seq in 2..20 {
            t += 40 * MS;
            assert_eq!(
                b.on_command(&cmd(CommandKind::Heartbeat, seq, t, 500), t),
                None
            );
            assert_eq!(b.tick(t + MS), None);
        }
        let last = t;
        let mut stopped_at = None;
        while stopped_at.is_none() {
            t += MS;
            if let Some((m, r)) = b.tick(t) {
                assert_eq!((m, r), (Motion::Stop, Reason::Deadman));
                stopped_at = Some(t);
            }
        }
        let after = stopped_at.unwrap() - last;
        assert!(after > 250 * MS && after <= 252 * MS, "{after}");
        assert_eq!(b.stats.deadman_stops, 1);
        assert!(!b.moving());
    }

    #[test]
    fn late_and_stale_commands_are_ignored_but_stop_is_always_obeyed() {
        let mut b = Bridge::new(BridgeConfig::default());
        // A start that arrives after its deadline does not move the robot.
        assert_eq!(
            b.on_command(&cmd(CommandKind::Start, 1, 0, 100), 150 * MS),
            None
        );
        assert_eq!(b.stats.late, 1);
        assert!(
            b.on_command(&cmd(CommandKind::Start, 2, 0, 100), 10 * MS)
                .is_some()
        );
        // A reordered heartbeat (older sequence) is stale.
        assert_eq!(
            b.on_command(&cmd(CommandKind::Heartbeat, 1, 0, 100), 20 * MS),
            None
        );
        assert_eq!(b.stats.stale, 1);
        // The deadline of the last command stops it before the deadman would.
        assert_eq!(b.tick(90 * MS), None);
        assert_eq!(b.tick(101 * MS), Some((Motion::Stop, Reason::Deadline)));
        // A stop long after any deadline is still obeyed.
        assert!(
            b.on_command(&cmd(CommandKind::Start, 3, 200 * MS, 250), 200 * MS)
                .is_some()
        );
        assert_eq!(
            b.on_command(&cmd(CommandKind::Stop, 4, 0, 1), 900 * MS),
            Some((Motion::Stop, Reason::Commanded))
        );
    }

    #[test]
    fn a_start_without_a_deadline_is_refused_and_a_far_one_is_cut_short() {
        let mut b = Bridge::new(BridgeConfig::default());
        // deadline 0 no longer turns the deadline off.
        assert_eq!(b.on_command(&cmd(CommandKind::Start, 1, 0, 0), 0), None);
        assert_eq!((b.stats.late, b.refused), (1, Some(Refusal::Late)));
        // A deadline an hour ahead counts as max_deadline_ns (1 s) from arrival,
        // and heartbeats cannot stretch it either.
        assert!(
            b.on_command(&cmd(CommandKind::Start, 2, 0, 3_600_000), 0)
                .is_some()
        );
        let mut t = 0;
        let mut stop = None;
        for seq in 3..100 {
            t += 20 * MS;
            b.on_command(&cmd(CommandKind::Heartbeat, seq, t, 3_600_000), t);
            if t >= 200 * MS {
                break;
            }
        }
        while stop.is_none() {
            t += MS;
            stop = b.tick(t);
        }
        assert_eq!(stop, Some((Motion::Stop, Reason::Deadman)));
        assert!(t - 200 * MS <= 252 * MS, "{t}");
    }

    #[test]
    fn a_new_issuer_is_not_stale_but_an_old_issuers_replay_is() {
        let mut b = Bridge::new(BridgeConfig::default());
        assert!(
            b.on_command(&cmd(CommandKind::Start, 50, 0, 250), 0)
                .is_some()
        );
        assert!(
            b.on_command(&cmd(CommandKind::Stop, 51, 0, 250), MS)
                .is_some()
        );
        // The service restarted: its counter starts again.
        let mut c = cmd(CommandKind::Start, 1, 0, 250);
        c.issuer = "w0-restarted".into();
        assert!(b.on_command(&c, 2 * MS).is_some());
        // The old issuer's start, played again after the new one spoke: refused.
        assert_eq!(
            b.on_command(&cmd(CommandKind::Start, 50, 0, 250), 3 * MS),
            None
        );
        assert_eq!(b.refused, Some(Refusal::Stale));
    }

    #[test]
    fn with_a_key_only_the_cells_mac_moves_the_robot() {
        let (mut b, cell, key) = keyed();
        // An intruder without the key: start and heartbeats never move it.
        for seq in 1..20 {
            let kind = if seq == 1 {
                CommandKind::Start
            } else {
                CommandKind::Heartbeat
            };
            let t = seq as i64 * 40 * MS;
            assert_eq!(b.on_command(&cmd(kind, seq, t, 250), t), None);
            let mut forged = cmd(kind, seq + 100, t, 250);
            forged.mac = vec![0; 32];
            assert_eq!(b.on_command(&forged, t), None);
        }
        assert!(!b.moving());
        assert_eq!(b.stats.unauthenticated, 38);
        assert_eq!(b.stats.accepted, 0);
        // Signed for another cell: refused too.
        let mut elsewhere = cmd(CommandKind::Start, 200, 0, 250);
        auth::sign(&mut elsewhere, &CellId::new("lab", "c2").unwrap(), &key);
        assert_eq!(b.on_command(&elsewhere, 0), None);
        // The worker's signed start moves it; the same bytes again do not.
        let mut start = cmd(CommandKind::Start, 201, 0, 250);
        auth::sign(&mut start, &cell, &key);
        assert!(b.on_command(&start, MS).is_some());
        let mut stop = cmd(CommandKind::Stop, 202, 0, 250);
        auth::sign(&mut stop, &cell, &key);
        assert!(b.on_command(&stop, 2 * MS).is_some());
        assert_eq!(b.on_command(&start, 3 * MS), None);
        assert_eq!(b.refused, Some(Refusal::Stale));
        assert!(!b.moving());
    }

    #[test]
    fn every_stop_is_acknowledged_by_a_report() {
        let mut b = Bridge::new(BridgeConfig::default());
        assert_eq!(b.report(0, false), None);
        b.on_command(&cmd(CommandKind::Start, 1, 0, 250), 0);
        let r = b.report(MS, false).expect("a start changes the motion");
        assert!(r.moving);
        assert_eq!(b.report(2 * MS, false), None);
        b.on_command(&cmd(CommandKind::Stop, 2, 0, 250), 3 * MS);
        let r = b.report(4 * MS, false).expect("the stop's acknowledgement");
        assert!(!r.moving);
        assert_eq!(
            (r.last_kind, r.last_sequence),
            (CommandKind::Stop as i32, 2)
        );
        // A repeated stop while still: acknowledged again.
        b.on_command(&cmd(CommandKind::Stop, 3, 0, 250), 5 * MS);
        let r = b.report(6 * MS, false).expect("acknowledged again");
        assert_eq!(r.last_sequence, 3);
        assert_eq!(r.sequence, 3);
        // Refusals show in the next report.
        b.on_command(&cmd(CommandKind::Start, 1, 0, 250), 7 * MS);
        assert_eq!(b.report(8 * MS, true).unwrap().refused_replayed, 1);
    }
}
