//! The gateway's only way to the rest of the system: Zenoh. Subscribers feed
//! the [`View`]; queries reach the inference service's `target`, `control`
//! and pour-history queryables and the agents' `info`.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use pour_proto::keys::{self, CellId, Key, Queryable, Stream};
use pour_proto::v1::{
    CellInfo, ContainerProfile, ContainerSpec, GroundTruth, HeightEstimate, PourCommand,
    PourStatus, TargetReply, TargetRequest,
};
use pour_zenoh::zenoh::Session;
use pour_zenoh::{decode, encode, now_ns};
use prost::Message;

use crate::signal_store::SignalStore;
use crate::signals::Signals;
use crate::view::{SharedView, Update};

const QUERY_TIMEOUT: Duration = Duration::from_secs(2);

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("no answer from {0} (is the inference service running?)")]
    NoAnswer(String),
    #[error("{0}")]
    Zenoh(String),
    #[error(transparent)]
    Decode(#[from] pour_zenoh::DecodeError),
}

/// Counters of what could not be used.
#[derive(Debug, Default)]
pub struct LinkStats {
    pub malformed: std::sync::atomic::AtomicU64,
}

#[derive(Debug, Clone)]
pub struct Link {
    pub session: Session,
    pub site: String,
    pub view: Arc<SharedView>,
    /// The latest service counters (JSON), for model info.
    pub service_stats: Arc<Mutex<Option<serde_json::Value>>>,
    pub stats: Arc<LinkStats>,
    /// Cells' spectrograms and F/T, recorded while they pour.
    pub signals: Arc<SignalStore>,
}

fn update_of(stream: Stream, bytes: &[u8]) -> Option<Update> {
    Some(match stream {
        Stream::EstHeight => Update::Estimate(HeightEstimate::decode(bytes).ok()?),
        Stream::Status => Update::Status(PourStatus::decode(bytes).ok()?),
        Stream::Profile => Update::Profile(ContainerProfile::decode(bytes).ok()?),
        Stream::Truth => Update::Truth(GroundTruth::decode(bytes).ok()?),
        _ => return None,
    })
}

impl Link {
    /// Subscribes to everything the dashboard shows. The subscribers live as
    /// long as the session.
    pub async fn start(session: Session, site: &str) -> Result<Self, LinkError> {
        let link = Link {
            session: session.clone(),
            site: site.to_owned(),
            view: Arc::default(),
            service_stats: Arc::default(),
            stats: Arc::default(),
            signals: Arc::default(),
        };
        let zerr = |e: pour_zenoh::zenoh::Error| LinkError::Zenoh(e.to_string());
        let kerr = |e: keys::KeyError| LinkError::Zenoh(e.to_string());
        for stream in [
            Stream::EstHeight,
            Stream::Status,
            Stream::Profile,
            Stream::Truth,
        ] {
            let l = link.clone();
            session
                .declare_subscriber(keys::stream_of_all_cells(Some(site), stream).map_err(kerr)?)
                .callback(move |sample| {
                    let Ok(Key::Stream { cell, stream }) = keys::parse(sample.key_expr().as_str())
                    else {
                        return;
                    };
                    match update_of(stream, &sample.payload().to_bytes()) {
                        Some(u) => l.apply(&cell, u),
                        None => {
                            l.stats
                                .malformed
                                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        }
                    }
                })
                .background()
                .await
                .map_err(zerr)?;
        }
        let l = link.clone();
        session
            .liveliness()
            .declare_subscriber(keys::liveliness_of_all_cells(Some(site)).map_err(kerr)?)
            .history(true)
            .callback(move |sample| {
                let key = sample.key_expr().as_str();
                let Some((cell, agent)) = keys::alive_of_key(key) else {
                    return;
                };
                let present = sample.kind() == pour_zenoh::zenoh::sample::SampleKind::Put;
                l.apply(&cell, Update::Agent { agent, present });
            })
            .background()
            .await
            .map_err(zerr)?;
        let l = link.clone();
        session
            .declare_subscriber(keys::service_stats(site).map_err(kerr)?)
            .callback(move |sample| {
                if let Ok(v) = serde_json::from_slice(&sample.payload().to_bytes())
                    && let Ok(mut s) = l.service_stats.lock()
                {
                    *s = Some(v);
                }
            })
            .background()
            .await
            .map_err(zerr)?;
        tokio::runtime::Handle::try_current()
            .map_err(|e| LinkError::Zenoh(format!("the link needs a tokio runtime: {e}")))?
            .spawn(crate::signal_store::keep(link.clone()));
        Ok(link)
    }

    fn apply(&self, cell: &CellId, u: Update) {
        let now = now_ns();
        if let Update::Status(s) = &u {
            self.signals.status(cell, s, now);
        }
        let new = {
            let mut v = self.view.lock();
            let new = !v.has_info(cell) && !v.contains(cell);
            v.apply(cell, u, now);
            new
        };
        if new {
            self.ask_info(cell.clone());
        }
    }

    fn ask_info(&self, cell: CellId) {
        let Ok(handle) = tokio::runtime::Handle::try_current() else {
            return;
        };
        let l = self.clone();
        handle.spawn(async move {
            for _ in 0..3 {
                if let Ok(info) = l
                    .query::<(), CellInfo>(&cell.queryable(Queryable::Info), None)
                    .await
                {
                    l.apply(&cell, Update::Info(info));
                    return;
                }
                tokio::time::sleep(Duration::from_secs(3)).await;
            }
        });
    }

    async fn query<M: Message, R: Message + Default>(
        &self,
        key: &str,
        req: Option<&M>,
    ) -> Result<R, LinkError> {
        let mut get = self.session.get(key).timeout(QUERY_TIMEOUT);
        if let Some(m) = req {
            get = get.payload(encode(m));
        }
        let replies = get.await.map_err(|e| LinkError::Zenoh(e.to_string()))?;
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                return Ok(decode::<R>(key, sample.payload())?);
            }
        }
        Err(LinkError::NoAnswer(key.to_owned()))
    }

    pub async fn set_target(
        &self,
        cell: &CellId,
        req: &TargetRequest,
    ) -> Result<TargetReply, LinkError> {
        self.query(&cell.queryable(Queryable::Target), Some(req))
            .await
    }

    pub async fn command(
        &self,
        cell: &CellId,
        cmd: &PourCommand,
    ) -> Result<TargetReply, LinkError> {
        self.query(&cell.queryable(Queryable::Control), Some(cmd))
            .await
    }

    /// Tells the service which container is in the cell.
    pub async fn choose_container(
        &self,
        cell: &CellId,
        spec: &ContainerSpec,
    ) -> Result<TargetReply, LinkError> {
        self.query(&cell.queryable(Queryable::Container), Some(spec))
            .await
    }

    /// Feeds `signals` with the cell's audio and F/T until the returned
    /// subscribers are dropped.
    pub async fn watch_signals(
        &self,
        cell: &CellId,
        signals: Arc<Mutex<Signals>>,
    ) -> Result<SignalWatch, LinkError> {
        let audio = self
            .feed(
                cell.stream(Stream::Audio),
                signals.clone(),
                Signals::push_audio,
            )
            .await?;
        let ft = self
            .feed(cell.stream(Stream::Ft), signals, Signals::push_ft)
            .await?;
        Ok(SignalWatch {
            _audio: audio,
            _ft: ft,
        })
    }

    /// A subscriber decoding `M` on `key` into `signals` through `push`.
    async fn feed<M: Message + Default + 'static>(
        &self,
        key: String,
        signals: Arc<Mutex<Signals>>,
        push: fn(&mut Signals, &M),
    ) -> Result<pour_zenoh::zenoh::pubsub::Subscriber<()>, LinkError> {
        self.session
            .declare_subscriber(key)
            .callback(move |sample| {
                if let Ok(m) = M::decode(&*sample.payload().to_bytes()) {
                    let mut s = signals
                        .lock()
                        .unwrap_or_else(std::sync::PoisonError::into_inner);
                    push(&mut s, &m);
                }
            })
            .await
            .map_err(|e| LinkError::Zenoh(e.to_string()))
    }

    /// Pour history from every inference worker of the site, merged
    /// ([`crate::history`]).
    pub async fn pours(&self, params: &str, limit: usize) -> Result<serde_json::Value, LinkError> {
        let key = keys::service_pours(&self.site).map_err(|e| LinkError::Zenoh(e.to_string()))?;
        let bodies = self
            .ask_every_service(&key, params, None, "pour history")
            .await?;
        crate::history::merge(bodies, limit).ok_or(LinkError::NoAnswer(key))
    }

    /// Asks every inference service of the site to store `ack` with one of
    /// `cell`'s pours; their answers (the pour's row, or `{"error"}`).
    pub async fn acknowledge(
        &self,
        cell: &CellId,
        ack: &pour_proto::v1::PourAck,
    ) -> Result<Vec<serde_json::Value>, LinkError> {
        let key = keys::pour_ack(cell);
        let bodies = self
            .ask_every_service(&key, "", Some(encode(ack)), "acknowledgement")
            .await?;
        if bodies.is_empty() {
            return Err(LinkError::NoAnswer(key));
        }
        Ok(bodies)
    }

    /// The containers' end corrections (all, or `container`'s), or, with
    /// `reset`, whether the site's inference services had one of
    /// `container` to forget: every service of the site is asked.
    pub async fn calibrations(
        &self,
        container: Option<&str>,
        reset: bool,
    ) -> Result<Vec<serde_json::Value>, LinkError> {
        let key =
            keys::service_calibrations(&self.site).map_err(|e| LinkError::Zenoh(e.to_string()))?;
        let mut params = Vec::new();
        if let Some(id) = container {
            params.push(format!("container={id}"));
        }
        if reset {
            params.push("reset=true".to_owned());
        }
        let bodies = self
            .ask_every_service(&key, &params.join(";"), None, "calibrations")
            .await?;
        if bodies.is_empty() {
            return Err(LinkError::NoAnswer(key));
        }
        Ok(bodies)
    }

    /// The JSON answers of every inference service of the site to a query
    /// on `key` with selector parameters `params` (and `payload`).
    async fn ask_every_service(
        &self,
        key: &str,
        params: &str,
        payload: Option<Vec<u8>>,
        what: &str,
    ) -> Result<Vec<serde_json::Value>, LinkError> {
        use pour_zenoh::zenoh::query::{ConsolidationMode, QueryTarget};
        let mut get = self
            .session
            .get(format!("{key}?{params}"))
            .target(QueryTarget::All)
            .consolidation(ConsolidationMode::None)
            .timeout(QUERY_TIMEOUT);
        if let Some(p) = payload {
            get = get.payload(p);
        }
        let replies = get.await.map_err(|e| LinkError::Zenoh(e.to_string()))?;
        let mut bodies = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                let body = serde_json::from_slice(&sample.payload().to_bytes())
                    .map_err(|e| LinkError::Zenoh(format!("{what}: {e}")))?;
                bodies.push(body);
            }
        }
        Ok(bodies)
    }
}

/// The subscribers of one watched cell's raw signals; dropping it stops them.
#[derive(Debug)]
pub struct SignalWatch {
    _audio: pour_zenoh::zenoh::pubsub::Subscriber<()>,
    _ft: pour_zenoh::zenoh::pubsub::Subscriber<()>,
}
