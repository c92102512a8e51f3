//! Mode requests from ground stations (DO_SET_MODE, DO_SET_STANDARD_MODE,
//! SET_MODE) performed by the commander, and the mode the vehicle shows
//! (HEARTBEAT, CURRENT_MODE, AVAILABLE_MODES). The PX4 encoding is in
//! [`super::px4_mode`].

use mavlink::dialects::common::{
    MavMessage, MavModeFlag, MavModeProperty, MavResult, MavSeverity, MavStandardMode,
    AVAILABLE_MODES_DATA, CURRENT_MODE_DATA,
};
use num_traits::FromPrimitive;

use super::commander::{FlightMode, Refusal};
use super::px4_mode::{ModeError, ModeRequest, Px4Mode, AVAILABLE};
use super::{After, Core};

impl Core {
    /// The PX4 mode the vehicle is in now.
    pub(super) fn px4_mode(&self) -> Px4Mode {
        let starting_mission = self
            .reference
            .as_ref()
            .is_some_and(|r| matches!(r.after, After::Mission { .. }));
        Px4Mode::of(self.mode, starting_mission)
    }

    pub(super) fn current_mode(&self) -> MavMessage {
        let m = self.px4_mode();
        MavMessage::CURRENT_MODE(CURRENT_MODE_DATA {
            custom_mode: m.custom_mode(),
            intended_custom_mode: m.custom_mode(),
            standard_mode: m.standard(),
        })
    }

    /// A new mode goes out at once (HEARTBEAT and CURRENT_MODE), not at
    /// the next 1 Hz heartbeat: ground stations follow a mode change
    /// without a second's lag.
    pub(super) fn announce_mode_change(&mut self) {
        let now = self.px4_mode();
        if self.shown_mode != Some(now) {
            self.shown_mode = Some(now);
            let hb = self.heartbeat();
            self.send_gcs(&hb);
            let cm = self.current_mode();
            self.send_gcs(&cm);
        }
    }

    /// MAV_CMD_DO_SET_MODE, decoded: the result for its COMMAND_ACK.
    pub(super) fn mode_command(&mut self, req: Result<ModeRequest, ModeError>) -> MavResult {
        let req = match req {
            Ok(r) => r,
            Err(e) => {
                self.text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("Mode change refused: {e}"),
                );
                return match e {
                    ModeError::BadNumber(_) => MavResult::MAV_RESULT_DENIED,
                    _ => MavResult::MAV_RESULT_UNSUPPORTED,
                };
            }
        };
        match self.enter_mode(req) {
            Ok(()) => {
                // Seen in the HEARTBEAT right after the ACK.
                self.announce_mode_change();
                MavResult::MAV_RESULT_ACCEPTED
            }
            Err(e) => {
                self.text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("Mode change refused: {e}"),
                );
                MavResult::MAV_RESULT_DENIED
            }
        }
    }

    /// MAV_CMD_DO_SET_STANDARD_MODE: param1 a MAV_STANDARD_MODE.
    pub(super) fn standard_mode_command(&mut self, p1: f32) -> MavResult {
        let standard = (p1.is_finite() && p1 >= 0.0 && p1.fract() == 0.0)
            .then(|| MavStandardMode::from_u32(p1 as u32))
            .flatten();
        match standard.and_then(Px4Mode::of_standard) {
            Some(m) => self.mode_command(ModeRequest::of(m)),
            None => {
                self.text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("Mode change refused: standard mode {p1} not available"),
                );
                // What the standard-modes protocol asks for an unsupported mode.
                MavResult::MAV_RESULT_FAILED
            }
        }
    }

    /// The SET_MODE message (no ACK in the protocol: the HEARTBEAT shows
    /// the outcome, a STATUSTEXT says why not).
    pub(super) fn set_mode_message(&mut self, base: MavModeFlag, custom_mode: u32) {
        let _ = self.mode_command(ModeRequest::of_set_mode(base, custom_mode));
    }

    /// Perform a mode request, or say why it cannot be entered now. Asking
    /// for the mode the vehicle is in is done already.
    fn enter_mode(&mut self, req: ModeRequest) -> Result<(), Refusal> {
        let now = self.px4_mode();
        if ModeRequest::of(now) == Ok(req) {
            return Ok(());
        }
        match req {
            // On the ground the vehicle shows Hold already (above).
            ModeRequest::Hold => {
                self.hold_here();
                if self.mode != FlightMode::Hold {
                    return Err(Refusal::NoFcState);
                }
                self.text(MavSeverity::MAV_SEVERITY_INFO, "Holding");
                Ok(())
            }
            ModeRequest::Takeoff => self.takeoff(f32::NAN),
            ModeRequest::Mission => self.mission_start(0.0),
            ModeRequest::ReturnToLaunch => self.return_to_launch(),
            ModeRequest::Land => self.land(),
        }
    }
}

/// AVAILABLE_MODES for MAV_CMD_REQUEST_MESSAGE param2: 0 all modes, else
/// the one at that index (from 1); nothing for an index out of range.
pub(super) fn available_modes(index: f32) -> Vec<MavMessage> {
    let n = AVAILABLE.len();
    let one = |i: usize| {
        let m = AVAILABLE[i];
        let mut name = [0u8; 35];
        let text = m.name();
        name[..text.len()].copy_from_slice(text.as_bytes());
        MavMessage::AVAILABLE_MODES(AVAILABLE_MODES_DATA {
            custom_mode: m.custom_mode(),
            properties: MavModeProperty::empty(),
            number_modes: n as u8,
            mode_index: (i + 1) as u8,
            standard_mode: m.standard(),
            mode_name: name.into(),
        })
    };
    if index == 0.0 || index.is_nan() {
        (0..n).map(one).collect()
    } else if index >= 1.0 && index.fract() == 0.0 && (index as usize) <= n {
        vec![one(index as usize - 1)]
    } else {
        Vec::new()
    }
}
