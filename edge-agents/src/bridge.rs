//! The robot bridge's core: pour commands in, motion orders out, and the
//! deadman that stops a moving robot when commands stop arriving. Sans-IO:
//! time is an argument; the adapters (simulated robot, Universal Robots)
//! only carry out the [`Motion`]s.
//!
//! Rules (docs/wire.md, `PourCommand`):
//! - START begins the motion; HEARTBEAT keeps it alive; STOP and ABORT end it
//!   (always obeyed, however late).
//! - A START or HEARTBEAT that arrives after its `deadline_ns` is ignored.
//! - While moving, the robot stops by itself when no START or HEARTBEAT has
//!   been accepted for `deadman` (250 ms) or its last deadline has passed.
//! - A command whose sequence is not newer than the last one from the same
//!   issuer is a duplicate or reordered and is ignored.

use pour_proto::v1::{CommandKind, PourCommand};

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

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BridgeConfig {
    pub deadman_ns: i64,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        Self {
            deadman_ns: 250_000_000,
        }
    }
}

/// Counters of what the bridge refused or did by itself.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct BridgeStats {
    pub accepted: u64,
    pub late: u64,
    pub stale: u64,
    pub unknown: u64,
    pub deadman_stops: u64,
}

#[derive(Debug, Clone)]
pub struct Bridge {
    cfg: BridgeConfig,
    moving: bool,
    last_alive_ns: i64,
    deadline_ns: i64,
    last: Option<(String, u64)>,
    pub stats: BridgeStats,
}

impl Bridge {
    pub fn new(cfg: BridgeConfig) -> Self {
        Self {
            cfg,
            moving: false,
            last_alive_ns: 0,
            deadline_ns: 0,
            last: None,
            stats: BridgeStats::default(),
        }
    }

    /// The robot is (as far as the bridge knows) executing a pour motion.
    pub fn moving(&self) -> bool {
        self.moving
    }

    /// Handles one command received at `now_ns`.
    pub fn on_command(&mut self, cmd: &PourCommand, now_ns: i64) -> Option<(Motion, Reason)> {
        if let Some((issuer, seq)) = &self.last
            && *issuer == cmd.issuer
            && cmd.sequence <= *seq
        {
            self.stats.stale += 1;
            return None;
        }
        let kind = CommandKind::try_from(cmd.kind).unwrap_or(CommandKind::Unspecified);
        let late = cmd.deadline_ns != 0 && now_ns > cmd.deadline_ns;
        match kind {
            CommandKind::Start | CommandKind::Heartbeat if late => {
                self.stats.late += 1;
                return None;
            }
            CommandKind::Unspecified => {
                self.stats.unknown += 1;
                return None;
            }
            _ => {}
        }
        self.stats.accepted += 1;
        self.last = Some((cmd.issuer.clone(), cmd.sequence));
        match kind {
            CommandKind::Start => {
                self.last_alive_ns = now_ns;
                self.deadline_ns = cmd.deadline_ns;
                if self.moving {
                    None
                } else {
                    self.moving = true;
                    Some((Motion::Start, Reason::Commanded))
                }
            }
            CommandKind::Heartbeat => {
                if self.moving {
                    self.last_alive_ns = now_ns;
                    self.deadline_ns = cmd.deadline_ns;
                }
                None
            }
            _ => self.halt(Reason::Commanded),
        }
    }

    fn halt(&mut self, reason: Reason) -> Option<(Motion, Reason)> {
        if !self.moving {
            return None;
        }
        self.moving = false;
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
        if self.deadline_ns != 0 && now_ns > self.deadline_ns {
            return self.halt(Reason::Deadline);
        }
        None
    }

    /// The adapter finished the motion on its own (the robot is upright).
    pub fn motion_ended(&mut self) {
        self.moving = false;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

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
        }
    }

    #[test]
    fn heartbeats_keep_it_moving_and_silence_stops_it_within_the_deadman() {
        let mut b = Bridge::new(BridgeConfig::default());
        assert_eq!(
            b.on_command(&cmd(CommandKind::Start, 1, 0, 0), 0),
            Some((Motion::Start, Reason::Commanded))
        );
        let mut t = 0;
        for seq in 2..20 {
            t += 40 * MS;
            assert_eq!(
                b.on_command(&cmd(CommandKind::Heartbeat, seq, t, 0), t),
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
            b.on_command(&cmd(CommandKind::Heartbeat, 1, 0, 0), 20 * MS),
            None
        );
        assert_eq!(b.stats.stale, 1);
        // The deadline of the last command stops it before the deadman would.
        assert_eq!(b.tick(90 * MS), None);
        assert_eq!(b.tick(101 * MS), Some((Motion::Stop, Reason::Deadline)));
        // A stop long after any deadline is still obeyed.
        assert!(
            b.on_command(&cmd(CommandKind::Start, 3, 0, 0), 200 * MS)
                .is_some()
        );
        assert_eq!(
            b.on_command(&cmd(CommandKind::Stop, 4, 0, 1), 900 * MS),
            Some((Motion::Stop, Reason::Commanded))
        );
    }

    #[test]
    fn a_new_issuer_is_not_stale() {
        let mut b = Bridge::new(BridgeConfig::default());
        assert!(
            b.on_command(&cmd(CommandKind::Start, 50, 0, 0), 0)
                .is_some()
        );
        assert!(
            b.on_command(&cmd(CommandKind::Stop, 51, 0, 0), MS)
                .is_some()
        );
        // The service restarted: its counter starts again.
        let mut c = cmd(CommandKind::Start, 1, 0, 0);
        c.issuer = "w0-restarted".into();
        assert!(b.on_command(&c, 2 * MS).is_some());
    }
}
