//! A minimal ground station over the project's own links: the client side
//! of the mission and command protocols, as QGroundControl or a pymavlink
//! script would speak them (MAVLINK-NOTES: MISSION_ITEM_INT, retries with a
//! rising `confirmation`, answers matched by command id).

// Older vehicles answer with the legacy MISSION_REQUEST; it is accepted.
#![allow(deprecated)]

use std::time::Duration;

use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavMessage, MavMissionResult, MavMissionType, MavModeFlag, MavResult,
    MavState, MavType, HEARTBEAT_DATA, MISSION_COUNT_DATA,
};
use mavlink::MavHeader;
use thiserror::Error;
use tokio::sync::mpsc;
use tokio::time::{timeout_at, Instant};

use crate::gcs::command::command_long;
use crate::gcs::mission_protocol::item_to_int;
use crate::link::{Endpoint, LinkError, LinkEvent, LinkHub, LinkId, Target};
use crate::mission::MissionItem;

/// The vehicle's ids (INTERFACES.md §1).
const VEHICLE: (u8, u8) = (1, 1);
/// Our ids: a GCS (MAV_COMP_ID_MISSIONPLANNER).
const GCS_SYSTEM: u8 = 255;
const GCS_COMPONENT: u8 = 190;
/// How long to wait for one answer before sending again.
const RETRY: Duration = Duration::from_millis(1500);
const RETRIES: u32 = 5;

#[derive(Debug, Error)]
pub enum StationError {
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error("no {what} from the vehicle within {secs:.0} s")]
    Timeout { what: String, secs: f64 },
    #[error("upload refused ({result:?}): {text}")]
    UploadRefused {
        result: MavMissionResult,
        text: String,
    },
    #[error("item {seq} cannot be sent: {why}")]
    Item { seq: u16, why: String },
    #[error("{command:?} answered {result:?}{}", text.as_ref().map(|t| format!(": {t}")).unwrap_or_default())]
    CommandRefused {
        command: MavCmd,
        result: MavResult,
        text: Option<String>,
    },
    #[error("the link closed")]
    Closed,
}

/// Something the vehicle said that a person watching would care about.
#[derive(Debug, Clone, PartialEq)]
pub enum Notice {
    Text(String),
    Reached(u16),
    /// Local position (NED) and FC time, s.
    Position([f64; 3], f64),
}

/// One ground-station connection to the vehicle.
pub struct Station {
    hub: LinkHub,
    link: LinkId,
    rx: mpsc::Receiver<LinkEvent>,
    confirmation: u8,
    /// A STATUSTEXT arriving in chunks: its id and the bytes so far.
    partial: Option<(u16, Vec<u8>)>,
    /// Every notice seen so far, in order.
    pub notices: Vec<Notice>,
    heartbeat: tokio::task::JoinHandle<()>,
}

fn header(sequence: u8) -> MavHeader {
    MavHeader {
        system_id: GCS_SYSTEM.into(),
        component_id: GCS_COMPONENT,
        sequence,
    }
}

impl Station {
    /// Connect to `endpoint` (e.g. `udpout:127.0.0.1:14550`) and send a
    /// GCS HEARTBEAT every second, so the vehicle counts us as its ground
    /// station (its GCS-loss failsafe watches this).
    pub async fn connect(endpoint: &Endpoint) -> Result<Self, StationError> {
        let (hub, rx) = LinkHub::new(4096);
        let link = hub.open(endpoint).await?;
        let beat = hub.clone();
        let heartbeat = tokio::spawn(async move {
            let mut every = tokio::time::interval(Duration::from_secs(1));
            loop {
                every.tick().await;
                let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: 0,
                    mavtype: MavType::MAV_TYPE_GCS,
                    autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                    base_mode: MavModeFlag::empty(),
                    system_status: MavState::MAV_STATE_ACTIVE,
                    mavlink_version: 3,
                });
                let seq = beat.next_sequence(link).unwrap_or(0);
                if beat.send(Target::Link(link), header(seq), &msg).is_err() {
                    break;
                }
            }
        });
        Ok(Self {
            hub,
            link,
            rx,
            confirmation: 0,
            partial: None,
            notices: Vec::new(),
            heartbeat,
        })
    }

    fn send(&self, msg: &MavMessage) -> Result<(), StationError> {
        let seq = self.hub.next_sequence(self.link)?;
        self.hub.send(Target::Link(self.link), header(seq), msg)?;
        Ok(())
    }

    /// The next vehicle message for which `pick` returns `Some`, or a
    /// timeout. Notices met on the way are recorded and handed to `watch`.
    pub async fn wait_for<T>(
        &mut self,
        what: &str,
        within: Duration,
        watch: &mut dyn FnMut(&Notice),
        mut pick: impl FnMut(&MavMessage) -> Option<T>,
    ) -> Result<T, StationError> {
        let deadline = Instant::now() + within;
        loop {
            let ev = match timeout_at(deadline, self.rx.recv()).await {
                Err(_) => {
                    return Err(StationError::Timeout {
                        what: what.into(),
                        secs: within.as_secs_f64(),
                    })
                }
                Ok(None) => return Err(StationError::Closed),
                Ok(Some(ev)) => ev,
            };
            if (ev.header.system_id, ev.header.component_id) != (VEHICLE.0.into(), VEHICLE.1) {
                continue;
            }
            let Ok(msg) = ev.msg else { continue };
            let notice = match &msg {
                MavMessage::STATUSTEXT(s) => self.text_chunk(s.id, &s.text[..]).map(Notice::Text),
                MavMessage::MISSION_ITEM_REACHED(r) => Some(Notice::Reached(r.seq)),
                MavMessage::LOCAL_POSITION_NED(p) => Some(Notice::Position(
                    [p.x as f64, p.y as f64, p.z as f64],
                    p.time_boot_ms as f64 / 1000.0,
                )),
                _ => None,
            };
            if let Some(n) = notice {
                watch(&n);
                if !matches!(n, Notice::Position(..)) {
                    self.notices.push(n);
                }
            }
            if let Some(v) = pick(&msg) {
                return Ok(v);
            }
        }
    }

    /// Reassemble STATUSTEXT chunks (MAVLink 2 `id`/`chunk_seq`): a text
    /// is whole at the first chunk with a NUL (shorter than 50 bytes), or
    /// when a chunk of another text starts. Bytes are joined before UTF-8
    /// decoding so a character split across chunks survives.
    fn text_chunk(&mut self, id: u16, bytes: &[u8]) -> Option<String> {
        let end = bytes.iter().position(|b| *b == 0);
        let chunk = &bytes[..end.unwrap_or(bytes.len())];
        let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
        if id == 0 {
            return Some(text(chunk));
        }
        let mut buf = match self.partial.take() {
            Some((pid, buf)) if pid == id => buf,
            _ => Vec::new(),
        };
        buf.extend_from_slice(chunk);
        if end.is_some() {
            Some(text(&buf))
        } else {
            self.partial = Some((id, buf));
            None
        }
    }

    /// The latest STATUSTEXT received, if any.
    pub fn last_text(&self) -> Option<&str> {
        self.notices.iter().rev().find_map(|n| match n {
            Notice::Text(t) => Some(t.as_str()),
            _ => None,
        })
    }

    /// Wait until the vehicle's HEARTBEAT is heard.
    pub async fn wait_heartbeat(&mut self, within: Duration) -> Result<(), StationError> {
        self.wait_for("HEARTBEAT", within, &mut |_| {}, |m| {
            matches!(m, MavMessage::HEARTBEAT(_)).then_some(())
        })
        .await
    }

    /// Upload `items` with MISSION_ITEM_INT; the vehicle plans the mission
    /// before it sends the final MISSION_ACK, so `plan_time` bounds that
    /// wait. Returns the STATUSTEXTs received during the upload.
    pub async fn upload(
        &mut self,
        items: &[MissionItem],
        plan_time: Duration,
        watch: &mut dyn FnMut(&Notice),
    ) -> Result<Vec<String>, StationError> {
        let wire = items
            .iter()
            .map(|it| {
                item_to_int(it, VEHICLE.0, VEHICLE.1).map_err(|e| StationError::Item {
                    seq: it.seq,
                    why: e.to_string(),
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: wire.len() as u16,
            target_system: VEHICLE.0,
            target_component: VEHICLE.1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            opaque_id: 0,
        });
        let first_text = self.notices.len();
        self.send(&count)?;
        let mut retries = 0;
        let mut last_request: Option<u16> = None;
        loop {
            // After the last item the vehicle plans, then ACKs.
            let within = if last_request == Some(wire.len() as u16 - 1) {
                plan_time + RETRY
            } else {
                RETRY
            };
            let got = self
                .wait_for("mission request", within, watch, |m| match m {
                    MavMessage::MISSION_REQUEST_INT(r)
                        if r.mission_type == MavMissionType::MAV_MISSION_TYPE_MISSION =>
                    {
                        Some(Ok(r.seq))
                    }
                    MavMessage::MISSION_REQUEST(r)
                        if r.mission_type == MavMissionType::MAV_MISSION_TYPE_MISSION =>
                    {
                        Some(Ok(r.seq))
                    }
                    MavMessage::MISSION_ACK(a)
                        if a.mission_type == MavMissionType::MAV_MISSION_TYPE_MISSION =>
                    {
                        Some(Err(a.mavtype))
                    }
                    _ => None,
                })
                .await;
            match got {
                Ok(Ok(seq)) => {
                    let Some(item) = wire.get(seq as usize) else {
                        continue;
                    };
                    retries = 0;
                    last_request = Some(seq);
                    self.send(&MavMessage::MISSION_ITEM_INT(item.clone()))?;
                }
                Ok(Err(MavMissionResult::MAV_MISSION_ACCEPTED)) => break,
                Ok(Err(result)) => {
                    let text = self.notices[first_text..]
                        .iter()
                        .rev()
                        .find_map(|n| match n {
                            Notice::Text(t) => Some(t.clone()),
                            _ => None,
                        })
                        .unwrap_or_default();
                    return Err(StationError::UploadRefused { result, text });
                }
                Err(StationError::Timeout { .. }) if retries < RETRIES => {
                    // Nothing heard: the vehicle re-requests on its own
                    // timeout; we resend what we last sent.
                    retries += 1;
                    match last_request {
                        None => self.send(&count)?,
                        Some(seq) => {
                            self.send(&MavMessage::MISSION_ITEM_INT(wire[seq as usize].clone()))?
                        }
                    }
                }
                Err(e) => return Err(e),
            }
        }
        Ok(self.notices[first_text..]
            .iter()
            .filter_map(|n| match n {
                Notice::Text(t) => Some(t.clone()),
                _ => None,
            })
            .collect())
    }

    /// COMMAND_LONG with retries (rising `confirmation`) until its
    /// COMMAND_ACK; anything but ACCEPTED is an error naming the reason
    /// the vehicle gave in STATUSTEXT, if it gave one.
    pub async fn command(
        &mut self,
        command: MavCmd,
        params: [f32; 7],
        watch: &mut dyn FnMut(&Notice),
    ) -> Result<(), StationError> {
        let first_text = self.notices.len();
        for attempt in 0..=RETRIES {
            self.confirmation = attempt as u8;
            self.send(&command_long(command, params, VEHICLE, self.confirmation))?;
            let got = self
                .wait_for("COMMAND_ACK", RETRY, watch, |m| match m {
                    MavMessage::COMMAND_ACK(a) if a.command == command => Some(a.result),
                    _ => None,
                })
                .await;
            match got {
                Ok(MavResult::MAV_RESULT_ACCEPTED) => return Ok(()),
                Ok(MavResult::MAV_RESULT_IN_PROGRESS) => continue,
                Ok(result) => {
                    let text = self.notices[first_text..]
                        .iter()
                        .rev()
                        .find_map(|n| match n {
                            Notice::Text(t) => Some(t.clone()),
                            _ => None,
                        });
                    return Err(StationError::CommandRefused {
                        command,
                        result,
                        text,
                    });
                }
                Err(StationError::Timeout { .. }) => continue,
                Err(e) => return Err(e),
            }
        }
        Err(StationError::Timeout {
            what: format!("COMMAND_ACK for {command:?}"),
            secs: RETRY.as_secs_f64() * (RETRIES + 1) as f64,
        })
    }
}

impl Drop for Station {
    fn drop(&mut self) {
        self.heartbeat.abort();
        self.hub.close();
    }
}
