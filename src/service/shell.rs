//! The tokio shell around the [`Core`]: it opens the links, reads the
//! clock, hands each frame, tick and plan result to the core with the
//! time, and performs the effects the core answers with (frames out, plans
//! on the blocking pool, flight-log rows to the file). Nothing here
//! decides anything.

use std::path::PathBuf;
use std::time::Duration;

use mavlink::MavHeader;
use morphlink_vehicle::Vehicle;
use thiserror::Error;
use tokio::sync::mpsc;
use tokio::time::Instant;

use super::missions::PlanDone;
use super::{
    flight_log, params, Core, CoreConfig, Effect, Input, PlanRequest, COMPANION_COMPONENT,
};
use crate::control::pilot::PilotError;
use crate::gcs::command::raw_command_ack;
use crate::gcs::params::{ParamError, ParamProtocol};
use crate::link::signing::{load_key, SigningKeyError};
use crate::link::{Endpoint, LinkError, LinkHub, LinkId, Signing, Target, TlogError, TlogWriter};
use crate::mission::GeoPoint;

/// Everything `serve` needs to start.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    pub gcs: Vec<Endpoint>,
    pub fc: Endpoint,
    pub vehicle: Vehicle,
    pub params_file: Option<PathBuf>,
    pub tlog: Option<PathBuf>,
    /// Signs and checks the ground-station links.
    pub signing_key: Option<PathBuf>,
    /// Signs and checks the FC link (may be the same key file).
    pub fc_signing_key: Option<PathBuf>,
    pub system_id: u8,
    /// Origin of local NED for missions in global frames (`--home`);
    /// `None`: learnt from the FC (see [`super::home`]).
    pub home: Option<GeoPoint>,
    /// CSV of every control step while flying (`flight_log::LAYOUT`).
    pub flight_log: Option<PathBuf>,
    /// Where signing timestamps persist (`--signing-state`; default beside
    /// `params_file`, see [`crate::link::SigningStore::beside`]).
    pub signing_state: Option<PathBuf>,
}

/// The addresses the links are bound to (port 0 resolved), once open.
#[derive(Debug, Clone)]
pub struct Bound {
    pub gcs: Vec<Option<std::net::SocketAddr>>,
    pub fc: Option<std::net::SocketAddr>,
}

#[derive(Debug, Error)]
pub enum ServeError {
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error("parameters: {0}")]
    Params(#[from] ParamError),
    #[error("tlog: {0}")]
    Tlog(#[from] TlogError),
    #[error("signing key: {0}")]
    Signing(#[from] SigningKeyError),
    #[error(transparent)]
    SigningState(#[from] crate::link::signing::SigningStoreError),
    #[error("controller settings: {0}")]
    Control(#[from] PilotError),
    #[error("system id must be 1..=255")]
    SystemId,
    #[error("flight log {path}: {source}")]
    FlightLog {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// Run the service until Ctrl-C (or the links fail to open), printing one
/// `LISTEN` line per link once they are open.
pub async fn run(cfg: ServeConfig) -> Result<(), ServeError> {
    let (gcs, fc) = (cfg.gcs.clone(), cfg.fc.clone());
    run_until(cfg, stop_signal(), move |b: &Bound| {
        for (ep, addr) in gcs.iter().zip(&b.gcs) {
            announce("gcs", ep, *addr);
        }
        announce("fc", &fc, b.fc);
    })
    .await
}

/// Run the service until `shutdown` completes; `on_bound` learns the bound
/// addresses once every link is open (in-process users such as
/// `morphlink demo` connect to them).
pub async fn run_until<S: std::future::Future>(
    cfg: ServeConfig,
    shutdown: S,
    on_bound: impl FnOnce(&Bound),
) -> Result<(), ServeError> {
    if cfg.system_id == 0 {
        return Err(ServeError::SystemId);
    }
    let (hub, mut rx) = LinkHub::new(4096);
    // Signing is per link: a flight controller on a wire usually does not
    // sign, the ground stations' radio link should.
    let gcs_signing = cfg.signing_key.as_deref().map(load_key).transpose()?;
    let fc_signing = cfg.fc_signing_key.as_deref().map(load_key).transpose()?;
    if let Some(path) = &cfg.tlog {
        hub.set_tlog(TlogWriter::create(path)?.boxed());
    }
    let flight_log = match &cfg.flight_log {
        Some(path) => Some(flight_log::FlightLogWriter::create(path).map_err(|source| {
            ServeError::FlightLog {
                path: path.clone(),
                source,
            }
        })?),
        None => None,
    };
    let mut gcs_links = Vec::new();
    let mut bound = Bound {
        gcs: Vec::new(),
        fc: None,
    };
    for ep in &cfg.gcs {
        let id = hub.open(ep).await?;
        hub.set_link_signing(id, gcs_signing.map(Signing::strict))?;
        bound.gcs.push(hub.local_addr(id)?);
        gcs_links.push(id);
    }
    // The FC's frames on a queue of their own, read first (below).
    let (fc_link, mut fc_rx) = hub.open_separate(&cfg.fc, FC_QUEUE).await?;
    hub.set_link_signing(fc_link, fc_signing.map(Signing::strict))?;
    bound.fc = hub.local_addr(fc_link)?;
    let store = cfg
        .signing_state
        .as_deref()
        .map(crate::link::SigningStore::new)
        .or_else(|| {
            cfg.params_file
                .as_deref()
                .map(crate::link::SigningStore::beside)
        });
    if let Some(store) = store.filter(|_| gcs_signing.is_some() || fc_signing.is_some()) {
        hub.persist_signing(store)?;
    }

    let proto = ParamProtocol::new(params::table()?, cfg.system_id, 1);
    let params = match &cfg.params_file {
        Some(p) => {
            let (proto, report) = proto.with_store(p)?;
            tracing::info!(?report, "parameters loaded from {}", p.display());
            proto
        }
        None => proto,
    };
    let (plan_tx, mut plan_rx) = mpsc::channel(4);
    let start = Instant::now();
    let unix_at_start = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    let (mut core, effects) = Core::new(
        CoreConfig {
            vehicle: cfg.vehicle.clone(),
            system_id: cfg.system_id,
            home: cfg.home,
            flight_log: flight_log.is_some(),
            unix_at_start,
        },
        params,
    )?;
    let mut shell = Shell {
        hub: hub.clone(),
        gcs_links,
        fc_link,
        system_id: cfg.system_id,
        vehicle: cfg.vehicle.clone(),
        plan_tx,
        flight_log,
    };
    shell.perform(effects);
    on_bound(&bound);

    let mut tick = tokio::time::interval(Duration::from_millis(10));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    tokio::pin!(shutdown);
    loop {
        // Biased, in this order: an FC state waiting is handled before
        // anything else, so GCS traffic cannot delay the control cycle; the
        // 10 ms tick (telemetry, failsafes) and plan results come before GCS
        // messages, so a flood that keeps that queue full cannot starve them.
        tokio::select! {
            biased;
            ev = fc_rx.recv() => {
                let Some(ev) = ev else { break };
                shell.perform(core.handle(start.elapsed(), Input::Fc(ev)));
            }
            _ = &mut shutdown => break,
            _ = tick.tick() => shell.perform(core.handle(start.elapsed(), Input::Tick)),
            Some(done) = plan_rx.recv() => {
                shell.perform(core.handle(start.elapsed(), Input::Planned(done)));
            }
            ev = rx.recv() => {
                let Some(ev) = ev else { break };
                shell.perform(core.handle(start.elapsed(), Input::Gcs(ev)));
            }
        }
    }
    if let Some(log) = shell.flight_log.as_mut() {
        log.flush();
    }
    hub.close();
    Ok(())
}

/// Ctrl-C, or SIGTERM on Unix (what service managers send): either stops
/// the service cleanly, so the signing state is saved.
async fn stop_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        if let Ok(mut term) = signal(SignalKind::terminate()) {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            }
            return;
        }
    }
    let _ = tokio::signal::ctrl_c().await;
}

fn announce(side: &str, ep: &Endpoint, addr: Option<std::net::SocketAddr>) {
    // One line per link on stdout so scripts can learn ports bound as 0.
    match addr {
        Some(a) => println!("LISTEN {side} {ep} {a}"),
        None => println!("LISTEN {side} {ep} -"),
    }
    use std::io::Write;
    let _ = std::io::stdout().flush();
}

/// Inbound queue of the FC link: several seconds of its telemetry.
const FC_QUEUE: usize = 1024;

/// What the shell holds to perform effects.
struct Shell {
    hub: LinkHub,
    gcs_links: Vec<LinkId>,
    fc_link: LinkId,
    system_id: u8,
    vehicle: Vehicle,
    plan_tx: mpsc::Sender<PlanDone>,
    flight_log: Option<flight_log::FlightLogWriter>,
}

impl Shell {
    fn header(&self, component_id: u8) -> MavHeader {
        MavHeader {
            system_id: self.system_id.into(),
            component_id,
            sequence: 0,
        }
    }

    /// Perform the core's effects, in order. A send that fails is logged,
    /// never fatal (a peer gone, a full queue).
    fn perform(&mut self, effects: Vec<Effect>) {
        for e in effects {
            let res = match e {
                Effect::ToFc(m) => self.hub.send(
                    Target::Link(self.fc_link),
                    self.header(COMPANION_COMPONENT),
                    &m,
                ),
                Effect::ForwardToFc(raw) => self.hub.send_raw(Target::Link(self.fc_link), &raw),
                Effect::ToGcs(m) => {
                    for l in &self.gcs_links {
                        let sent = self.hub.send(Target::Link(*l), self.header(1), &m);
                        if let Err(e) = sent {
                            tracing::debug!("gcs send: {e}");
                        }
                    }
                    Ok(())
                }
                Effect::ForwardToGcs(raw) => {
                    for l in &self.gcs_links {
                        let _ = self.hub.send_raw(Target::Link(*l), &raw);
                    }
                    Ok(())
                }
                Effect::ToPeer(peer, m) => self.hub.send(Target::Peer(peer), self.header(1), &m),
                Effect::RawCommandAck {
                    to,
                    command,
                    result,
                } => {
                    let hdr = MavHeader {
                        sequence: self.hub.next_sequence(to.peer.link).unwrap_or(0),
                        ..self.header(1)
                    };
                    let frame = raw_command_ack(hdr, command, result, to);
                    self.hub.send_raw(Target::Peer(to.peer), &frame)
                }
                Effect::Plan(req) => {
                    self.spawn_plan(req);
                    Ok(())
                }
                Effect::Log(row) => {
                    if let Some(log) = self.flight_log.as_mut() {
                        log.write(&row);
                    }
                    Ok(())
                }
                Effect::PeerPolicy(p) => {
                    self.hub.set_peer_policy(p);
                    Ok(())
                }
            };
            if let Err(e) = res {
                tracing::debug!("send: {e}");
            }
        }
    }

    /// Plan on the blocking pool (a long solve never stalls the control
    /// loop); the result comes back to the core as [`Input::Planned`].
    fn spawn_plan(&self, req: PlanRequest) {
        let vehicle = self.vehicle.clone();
        let tx = self.plan_tx.clone();
        tokio::task::spawn_blocking(move || {
            // Planning takes up to a second of CPU: under --rt-priority it
            // must not hold a core ahead of the control cycle.
            morphlink_wire::realtime::set_normal();
            let _ = tx.blocking_send(req.run(&vehicle));
        });
    }
}
