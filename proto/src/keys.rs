//! Zenoh key expressions: the one module that knows their shape.
//!
//! ```text
//! pour/v1/{site}/{cell}/{stream}        stream: audio ft scale est/height status
//!                                               profile cmd truth robot
//! pour/v1/{site}/{cell}/{queryable}     queryable: target info
//! pour/v1/{site}/{cell}/alive/{agent}   liveliness tokens
//! pour/v1/{site}/_inference/workers/{worker}   inference worker tokens
//! pour/v1/{site}/_inference/claims/{worker}/{instance}   one process's claim
//! pour/v1/{site}/_inference/unsharded/{instance}        of its worker id
//! pour/v1/{site}/**  pour/v1/{site}/{cell}/**  everything of a site or cell
//! ```
//!
//! Ids are validated before they reach a key: a `*` in a command key would
//! broadcast to every robot of a site, a `/` would shift every chunk after it.

use std::fmt;
use std::sync::Arc;

/// First two chunks of every key of this contract.
pub const ROOT: &str = "pour/v1";

/// Longest id accepted, in bytes.
pub const MAX_ID_LEN: usize = 64;

/// Characters that Zenoh gives a meaning in key expressions, or that we reserve.
const FORBIDDEN: &[char] = &['/', '*', '$', '#', '?', '@'];

/// What an id names; used in error messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IdKind {
    Site,
    Cell,
    Agent,
    Worker,
}

impl fmt::Display for IdKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            IdKind::Site => "site id",
            IdKind::Cell => "cell id",
            IdKind::Agent => "agent id",
            IdKind::Worker => "worker id",
        })
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    #[error("{kind} is empty")]
    Empty { kind: IdKind },
    #[error("{kind} {id:?} is longer than {MAX_ID_LEN} bytes")]
    TooLong { kind: IdKind, id: String },
    #[error("{kind} {id:?} contains {found:?} at byte {at}; ids may not contain / * $ # ? @")]
    Forbidden {
        kind: IdKind,
        id: String,
        found: char,
        at: usize,
    },
    #[error(
        "{kind} {id:?} contains a non-printable or whitespace character {found:?} at byte {at}"
    )]
    NonPrintable {
        kind: IdKind,
        id: String,
        found: char,
        at: usize,
    },
    #[error("{kind} {id:?} starts with '_', which is reserved for service keys")]
    Reserved { kind: IdKind, id: String },
    #[error("key {key:?} is not under {ROOT}/")]
    NotOurs { key: String },
    #[error("key {key:?} has an unknown suffix {suffix:?}")]
    UnknownSuffix { key: String, suffix: String },
}

/// Checks that `id` can be one chunk of a key expression.
pub fn validate_id(kind: IdKind, id: &str) -> Result<(), KeyError> {
    if id.is_empty() {
        return Err(KeyError::Empty { kind });
    }
    if id.len() > MAX_ID_LEN {
        return Err(KeyError::TooLong {
            kind,
            id: id.to_owned(),
        });
    }
    for (at, c) in id.char_indices() {
        if FORBIDDEN.contains(&c) {
            return Err(KeyError::Forbidden {
                kind,
                id: id.to_owned(),
                found: c,
                at,
            });
        }
        if c.is_control() || c.is_whitespace() {
            return Err(KeyError::NonPrintable {
                kind,
                id: id.to_owned(),
                found: c,
                at,
            });
        }
    }
    if id.starts_with('_') {
        return Err(KeyError::Reserved {
            kind,
            id: id.to_owned(),
        });
    }
    Ok(())
}

/// A published stream of one cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stream {
    /// `AudioFrame`, edge microphone or simulator.
    Audio,
    /// `WrenchBatch`, Net F/T agent or simulator.
    Ft,
    /// `ScaleReading`, scale agent or simulator.
    Scale,
    /// `HeightEstimate`, inference service.
    EstHeight,
    /// `PourStatus`, inference service (pour controller).
    Status,
    /// `ContainerProfile`, inference service.
    Profile,
    /// `PourCommand`, inference service to the robot bridge.
    Cmd,
    /// `GroundTruth`, simulator only; never an input.
    Truth,
    /// `RobotState`, the robot bridge: its arm's motion and what it refused.
    Robot,
}

impl Stream {
    pub const ALL: [Stream; 9] = [
        Stream::Audio,
        Stream::Ft,
        Stream::Scale,
        Stream::EstHeight,
        Stream::Status,
        Stream::Profile,
        Stream::Cmd,
        Stream::Truth,
        Stream::Robot,
    ];

    /// The key suffix after `{site}/{cell}/`.
    pub const fn suffix(self) -> &'static str {
        match self {
            Stream::Audio => "audio",
            Stream::Ft => "ft",
            Stream::Scale => "scale",
            Stream::EstHeight => "est/height",
            Stream::Status => "status",
            Stream::Profile => "profile",
            Stream::Cmd => "cmd",
            Stream::Truth => "truth",
            Stream::Robot => "robot",
        }
    }
}

/// A queryable of one cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Queryable {
    /// `TargetRequest` -> `TargetReply`, served by the inference service.
    Target,
    /// `CellInfo`, served by the cell's agents.
    Info,
    /// `PourCommand` (start, stop, abort) -> `TargetReply`, served by the
    /// inference service: operators' commands to the pour controller.
    Control,
    /// `ContainerSpec` -> `TargetReply`, served by the inference service: the
    /// operator names the container in the cell (between pours). The choice
    /// shows in `PourStatus.container_id`; a simulated cell places it.
    Container,
}

impl Queryable {
    pub const ALL: [Queryable; 4] = [
        Queryable::Target,
        Queryable::Info,
        Queryable::Control,
        Queryable::Container,
    ];

    pub const fn suffix(self) -> &'static str {
        match self {
            Queryable::Target => "target",
            Queryable::Info => "info",
            Queryable::Control => "control",
            Queryable::Container => "container",
        }
    }
}

const ALIVE: &str = "alive";

/// A validated `(site, cell)` pair: every key of one cell is built from it.
/// Shared strings: a cell's id goes with every output of a worker's hot
/// path, and a clone only counts a reference (no allocation).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct CellId {
    site: Arc<str>,
    cell: Arc<str>,
}

impl CellId {
    pub fn new(site: &str, cell: &str) -> Result<Self, KeyError> {
        validate_id(IdKind::Site, site)?;
        validate_id(IdKind::Cell, cell)?;
        Ok(Self {
            site: site.into(),
            cell: cell.into(),
        })
    }

    pub fn site(&self) -> &str {
        &self.site
    }

    pub fn cell(&self) -> &str {
        &self.cell
    }

    /// Key of one of the cell's streams.
    pub fn stream(&self, stream: Stream) -> String {
        format!("{ROOT}/{}/{}/{}", self.site, self.cell, stream.suffix())
    }

    /// Key of one of the cell's queryables.
    pub fn queryable(&self, queryable: Queryable) -> String {
        format!("{ROOT}/{}/{}/{}", self.site, self.cell, queryable.suffix())
    }

    /// Liveliness token of one agent of the cell.
    pub fn liveliness(&self, agent: &str) -> Result<String, KeyError> {
        validate_id(IdKind::Agent, agent)?;
        Ok(format!(
            "{ROOT}/{}/{}/{ALIVE}/{agent}",
            self.site, self.cell
        ))
    }

    /// Where an agent of the cell publishes its counters and state (JSON, 1 Hz).
    pub fn agent_status(&self, agent: &str) -> Result<String, KeyError> {
        validate_id(IdKind::Agent, agent)?;
        Ok(format!("{ROOT}/{}/{}/agents/{agent}", self.site, self.cell))
    }

    /// Matches the liveliness tokens of every agent of the cell.
    pub fn liveliness_any(&self) -> String {
        format!("{ROOT}/{}/{}/{ALIVE}/*", self.site, self.cell)
    }

    /// Matches every key of the cell (what a recorder of one cell takes).
    pub fn everything(&self) -> String {
        format!("{ROOT}/{}/{}/**", self.site, self.cell)
    }
}

impl fmt::Display for CellId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.site, self.cell)
    }
}

/// Matches one stream of every cell of a site (`None`: of every site).
pub fn stream_of_all_cells(site: Option<&str>, stream: Stream) -> Result<String, KeyError> {
    Ok(format!(
        "{ROOT}/{}/*/{}",
        site_chunk(site)?,
        stream.suffix()
    ))
}

/// Matches every key of a site, its service keys included (what a recorder
/// of the whole site takes).
pub fn everything_of_site(site: &str) -> Result<String, KeyError> {
    validate_id(IdKind::Site, site)?;
    Ok(format!("{ROOT}/{site}/**"))
}

/// Matches one queryable of every cell of a site (`None`: of every site).
pub fn queryable_of_all_cells(site: Option<&str>, q: Queryable) -> Result<String, KeyError> {
    Ok(format!("{ROOT}/{}/*/{}", site_chunk(site)?, q.suffix()))
}

/// Where the inference service of a site publishes its counters (JSON).
/// The `_` chunk cannot be a cell id, so it never collides with a cell.
pub fn service_stats(site: &str) -> Result<String, KeyError> {
    validate_id(IdKind::Site, site)?;
    Ok(format!("{ROOT}/{site}/_inference/stats"))
}

/// The inference service's pour-log queryable (JSON rows). Selector
/// parameters: `cell` (a cell id), `from_ns`, `to_ns`, `limit`.
pub fn service_pours(site: &str) -> Result<String, KeyError> {
    validate_id(IdKind::Site, site)?;
    Ok(format!("{ROOT}/{site}/_inference/pours"))
}

/// The inference service's book of containers' end corrections (JSON).
/// Selector parameters: `container` (an id; all when absent) and `reset`
/// (`reset=true` forgets that container's calibration).
pub fn service_calibrations(site: &str) -> Result<String, KeyError> {
    validate_id(IdKind::Site, site)?;
    Ok(format!("{ROOT}/{site}/_inference/calibrations"))
}

/// The liveliness token of one inference worker: the live set of these is
/// what the workers of a site share the cells by.
pub fn worker_liveliness(site: &str, worker: &str) -> Result<String, KeyError> {
    validate_id(IdKind::Site, site)?;
    validate_id(IdKind::Worker, worker)?;
    Ok(format!("{ROOT}/{site}/_inference/workers/{worker}"))
}

/// Matches the liveliness tokens of every inference worker of a site.
pub fn workers_of_site(site: &str) -> Result<String, KeyError> {
    validate_id(IdKind::Site, site)?;
    Ok(format!("{ROOT}/{site}/_inference/workers/*"))
}

/// Liveliness token of a service that serves every cell of a site alone
/// (unsharded); `id` names the process.
pub fn unsharded_service(site: &str, id: &str) -> Result<String, KeyError> {
    validate_id(IdKind::Site, site)?;
    validate_id(IdKind::Worker, id)?;
    Ok(format!("{ROOT}/{site}/_inference/unsharded/{id}"))
}

/// Matches the tokens of every unsharded service of a site.
pub fn unsharded_services_of_site(site: &str) -> Result<String, KeyError> {
    validate_id(IdKind::Site, site)?;
    Ok(format!("{ROOT}/{site}/_inference/unsharded/*"))
}

/// The liveliness token by which one process claims worker id `worker`
/// (`instance`: its start time and a nonce, ordered oldest first).
pub fn worker_claim(site: &str, worker: &str, instance: &str) -> Result<String, KeyError> {
    validate_id(IdKind::Site, site)?;
    validate_id(IdKind::Worker, worker)?;
    validate_id(IdKind::Worker, instance)?;
    Ok(format!(
        "{ROOT}/{site}/_inference/claims/{worker}/{instance}"
    ))
}

/// Matches every process's claim of worker id `worker`, or of every id
/// when `worker` is `None`.
pub fn worker_claims(site: &str, worker: Option<&str>) -> Result<String, KeyError> {
    validate_id(IdKind::Site, site)?;
    if let Some(w) = worker {
        validate_id(IdKind::Worker, w)?;
    }
    Ok(format!(
        "{ROOT}/{site}/_inference/claims/{}/*",
        worker.unwrap_or("*")
    ))
}

/// The instance at the end of a claim's or an unsharded service's key.
pub fn instance_of_claim(key: &str) -> Option<&str> {
    let rest = key.strip_prefix(ROOT)?.strip_prefix('/')?;
    let (_site, rest) = rest.split_once('/')?;
    let rest = rest.strip_prefix("_inference/")?;
    let instance = match rest.strip_prefix("unsharded/") {
        Some(i) => i,
        None => rest.strip_prefix("claims/")?.split_once('/')?.1,
    };
    validate_id(IdKind::Worker, instance)
        .ok()
        .map(|()| instance)
}

/// The worker id at the end of a worker token's key, if it is one.
pub fn worker_of_key(key: &str) -> Option<&str> {
    let rest = key.strip_prefix(ROOT)?.strip_prefix('/')?;
    let (_site, rest) = rest.split_once('/')?;
    let worker = rest.strip_prefix("_inference/workers/")?;
    validate_id(IdKind::Worker, worker).ok().map(|()| worker)
}

/// Where the worker that served a pour publishes its `PourRecord`.
pub fn pour_record(cell: &CellId) -> String {
    format!("{ROOT}/{}/_inference/records/{}", cell.site(), cell.cell())
}

/// Matches the pour records of every cell of a site.
pub fn pour_records_of_site(site: &str) -> Result<String, KeyError> {
    validate_id(IdKind::Site, site)?;
    Ok(format!("{ROOT}/{site}/_inference/records/*"))
}

/// The cell a pour record's key names.
pub fn cell_of_pour_record(key: &str) -> Option<CellId> {
    let rest = key.strip_prefix(ROOT)?.strip_prefix('/')?;
    let (site, rest) = rest.split_once('/')?;
    let cell = rest.strip_prefix("_inference/records/")?;
    CellId::new(site, cell).ok()
}

/// Where the gateway asks the inference services to store an operator's
/// acknowledgement of one of `cell`'s pours (`PourAck`).
pub fn pour_ack(cell: &CellId) -> String {
    format!("{ROOT}/{}/_inference/acks/{}", cell.site(), cell.cell())
}

/// Matches the acknowledgement keys of every cell of a site.
pub fn pour_acks_of_site(site: &str) -> Result<String, KeyError> {
    validate_id(IdKind::Site, site)?;
    Ok(format!("{ROOT}/{site}/_inference/acks/*"))
}

/// The cell an acknowledgement's key names.
pub fn cell_of_pour_ack(key: &str) -> Option<CellId> {
    let rest = key.strip_prefix(ROOT)?.strip_prefix('/')?;
    let (site, rest) = rest.split_once('/')?;
    let cell = rest.strip_prefix("_inference/acks/")?;
    CellId::new(site, cell).ok()
}

/// Matches every liveliness token of a site (`None`: of every site).
pub fn liveliness_of_all_cells(site: Option<&str>) -> Result<String, KeyError> {
    Ok(format!("{ROOT}/{}/*/{ALIVE}/*", site_chunk(site)?))
}

/// The cell and agent a liveliness token's key names, if it is one.
pub fn alive_of_key(key: &str) -> Option<(CellId, String)> {
    match parse(key) {
        Ok(Key::Alive { cell, agent }) => Some((cell, agent)),
        _ => None,
    }
}

fn site_chunk(site: Option<&str>) -> Result<&str, KeyError> {
    match site {
        Some(site) => validate_id(IdKind::Site, site).map(|()| site),
        None => Ok("*"),
    }
}

/// What a concrete key (as received in a sample or query) names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Key {
    Stream { cell: CellId, stream: Stream },
    Queryable { cell: CellId, queryable: Queryable },
    Alive { cell: CellId, agent: String },
}

impl Key {
    pub fn cell(&self) -> &CellId {
        match self {
            Key::Stream { cell, .. } | Key::Queryable { cell, .. } | Key::Alive { cell, .. } => {
                cell
            }
        }
    }
}

/// Parses a concrete key of this contract; wildcards are rejected as ids.
pub fn parse(key: &str) -> Result<Key, KeyError> {
    let not_ours = || KeyError::NotOurs {
        key: key.to_owned(),
    };
    let rest = key
        .strip_prefix(ROOT)
        .and_then(|r| r.strip_prefix('/'))
        .ok_or_else(not_ours)?;
    let mut parts = rest.splitn(3, '/');
    let (site, cell) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""));
    let cell = CellId::new(site, cell)?;
    let suffix = parts.next().unwrap_or("");
    if let Some(stream) = Stream::ALL.into_iter().find(|s| s.suffix() == suffix) {
        return Ok(Key::Stream { cell, stream });
    }
    if let Some(queryable) = Queryable::ALL.into_iter().find(|q| q.suffix() == suffix) {
        return Ok(Key::Queryable { cell, queryable });
    }
    if let Some(agent) = suffix.strip_prefix(ALIVE).and_then(|a| a.strip_prefix('/')) {
        validate_id(IdKind::Agent, agent)?;
        return Ok(Key::Alive {
            cell,
            agent: agent.to_owned(),
        });
    }
    Err(KeyError::UnknownSuffix {
        key: key.to_owned(),
        suffix: suffix.to_owned(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell() -> CellId {
        CellId::new("lab", "cell-1").unwrap()
    }

    #[test]
    fn builds_the_documented_shapes() {
        let c = cell();
        assert_eq!(c.stream(Stream::Audio), "pour/v1/lab/cell-1/audio");
        assert_eq!(c.stream(Stream::EstHeight), "pour/v1/lab/cell-1/est/height");
        assert_eq!(c.queryable(Queryable::Target), "pour/v1/lab/cell-1/target");
        assert_eq!(c.liveliness("sim").unwrap(), "pour/v1/lab/cell-1/alive/sim");
        assert_eq!(c.liveliness_any(), "pour/v1/lab/cell-1/alive/*");
        let w = worker_liveliness("lab", "w-2").unwrap();
        assert_eq!(w, "pour/v1/lab/_inference/workers/w-2");
        assert_eq!(worker_of_key(&w), Some("w-2"));
        assert_eq!(
            workers_of_site("lab").unwrap(),
            "pour/v1/lab/_inference/workers/*"
        );
        assert!(worker_liveliness("lab", "w/*").is_err());
        let claim = worker_claim("lab", "w-2", "0001-ab").unwrap();
        assert_eq!(claim, "pour/v1/lab/_inference/claims/w-2/0001-ab");
        assert_eq!(instance_of_claim(&claim), Some("0001-ab"));
        let u = unsharded_service("lab", "0002-cd").unwrap();
        assert_eq!(instance_of_claim(&u), Some("0002-cd"));
        assert_eq!(instance_of_claim(&w), None);
        assert_eq!(
            worker_claims("lab", None).unwrap(),
            "pour/v1/lab/_inference/claims/*/*"
        );
        assert!(worker_claims("lab", Some("*")).is_err());
        assert_eq!(worker_of_key("pour/v1/lab/cell-1/alive/sim"), None);
        let r = pour_record(&c);
        assert_eq!(r, "pour/v1/lab/_inference/records/cell-1");
        assert_eq!(cell_of_pour_record(&r), Some(c.clone()));
        assert_eq!(
            cell_of_pour_record("pour/v1/lab/_inference/records/*"),
            None
        );
        assert_eq!(
            pour_records_of_site("lab").unwrap(),
            "pour/v1/lab/_inference/records/*"
        );
        let a = pour_ack(&c);
        assert_eq!(a, "pour/v1/lab/_inference/acks/cell-1");
        assert_eq!(cell_of_pour_ack(&a), Some(c.clone()));
        assert_eq!(cell_of_pour_ack(&r), None);
        assert_eq!(
            pour_acks_of_site("lab").unwrap(),
            "pour/v1/lab/_inference/acks/*"
        );
        assert_eq!(
            stream_of_all_cells(Some("lab"), Stream::Ft).unwrap(),
            "pour/v1/lab/*/ft"
        );
        assert_eq!(
            stream_of_all_cells(None, Stream::Cmd).unwrap(),
            "pour/v1/*/*/cmd"
        );
        assert_eq!(
            liveliness_of_all_cells(Some("lab")).unwrap(),
            "pour/v1/lab/*/alive/*"
        );
    }

    #[test]
    fn every_built_key_parses_back() {
        let c = cell();
        for s in Stream::ALL {
            let parsed = parse(&c.stream(s)).unwrap();
            assert_eq!(
                parsed,
                Key::Stream {
                    cell: c.clone(),
                    stream: s
                }
            );
        }
        for q in Queryable::ALL {
            let parsed = parse(&c.queryable(q)).unwrap();
            assert_eq!(
                parsed,
                Key::Queryable {
                    cell: c.clone(),
                    queryable: q
                }
            );
        }
        let parsed = parse(&c.liveliness("robot").unwrap()).unwrap();
        assert_eq!(parsed.cell(), &c);
        assert_eq!(
            parsed,
            Key::Alive {
                cell: c,
                agent: "robot".into()
            }
        );
    }

    #[test]
    fn wildcards_of_a_site_and_a_cell() {
        assert_eq!(everything_of_site("lab").unwrap(), "pour/v1/lab/**");
        assert_eq!(cell().everything(), "pour/v1/lab/cell-1/**");
        assert_eq!(
            cell().liveliness_any(),
            format!("{}/{ALIVE}/*", cell().everything().trim_end_matches("/**"))
        );
        for bad in ["", "*", "**", "a/b", "_inference", "a b", "$x"] {
            assert!(everything_of_site(bad).is_err(), "{bad:?}");
            assert!(
                stream_of_all_cells(Some(bad), Stream::Audio).is_err(),
                "{bad:?}"
            );
            assert!(queryable_of_all_cells(Some(bad), Queryable::Info).is_err());
            assert!(liveliness_of_all_cells(Some(bad)).is_err(), "{bad:?}");
            assert!(workers_of_site(bad).is_err(), "{bad:?}");
            assert!(pour_records_of_site(bad).is_err(), "{bad:?}");
        }
        assert_eq!(
            queryable_of_all_cells(None, Queryable::Target).unwrap(),
            "pour/v1/*/*/target"
        );
        assert_eq!(
            liveliness_of_all_cells(None).unwrap(),
            "pour/v1/*/*/alive/*"
        );
    }

    #[test]
    fn liveliness_keys_name_cell_and_agent() {
        let (c, a) = alive_of_key("pour/v1/lab/c1/alive/sim").unwrap();
        assert_eq!((c.to_string(), a.as_str()), ("lab/c1".into(), "sim"));
        assert!(alive_of_key("pour/v1/lab/c1/status").is_none());
    }

    #[test]
    fn alive_keys_round_trip_and_refuse_bad_agents() {
        let c = cell();
        for agent in ["sim", "robot", "mic-0", "net.ft"] {
            let key = c.liveliness(agent).unwrap();
            assert_eq!(alive_of_key(&key), Some((c.clone(), agent.to_owned())));
        }
        for bad in ["", "*", "**", "a/b", "_x", "a b", "a?b", "a#b", "a@b"] {
            assert!(c.liveliness(bad).is_err(), "{bad:?}");
            assert!(c.agent_status(bad).is_err(), "{bad:?}");
            let key = format!("{}/{ALIVE}/{bad}", c.everything().trim_end_matches("/**"));
            assert_eq!(alive_of_key(&key), None, "{key}");
        }
        assert_eq!(alive_of_key(&c.liveliness_any()), None);
        assert_eq!(alive_of_key("pour/v1/lab/*/alive/sim"), None);
        assert_eq!(alive_of_key("pour/v2/lab/cell-1/alive/sim"), None);
        assert_eq!(
            alive_of_key(&worker_liveliness("lab", "w-1").unwrap()),
            None
        );
        let too_long = "a".repeat(MAX_ID_LEN + 1);
        assert!(matches!(
            c.liveliness(&too_long),
            Err(KeyError::TooLong {
                kind: IdKind::Agent,
                ..
            })
        ));
    }
}
