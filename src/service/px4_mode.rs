//! The vehicle's identity to ground stations: PX4's flight modes.
//!
//! The service heartbeats as a PX4 quadrotor so QGC, MAVSDK and MAVProxy
//! name its modes and their mode commands work. PX4 packs a mode into
//! HEARTBEAT/SET_MODE `custom_mode` as `main_mode << 16 | sub_mode << 24`
//! (`px4_custom_mode.h`); MAV_CMD_DO_SET_MODE carries base mode, main mode
//! and sub mode in params 1–3. This module maps the commander's states onto
//! those modes and decodes mode requests; the table is in docs/serve.md.

use mavlink::dialects::common::{MavModeFlag, MavStandardMode};

use super::commander::FlightMode;

/// PX4 main modes (`PX4_CUSTOM_MAIN_MODE`).
pub mod main {
    pub const MANUAL: u8 = 1;
    pub const ALTCTL: u8 = 2;
    pub const POSCTL: u8 = 3;
    pub const AUTO: u8 = 4;
    pub const ACRO: u8 = 5;
    pub const OFFBOARD: u8 = 6;
    pub const STABILIZED: u8 = 7;
}

/// PX4 sub modes of AUTO (`PX4_CUSTOM_SUB_MODE_AUTO`).
pub mod sub {
    pub const READY: u8 = 1;
    pub const TAKEOFF: u8 = 2;
    pub const LOITER: u8 = 3;
    pub const MISSION: u8 = 4;
    pub const RTL: u8 = 5;
    pub const LAND: u8 = 6;
}

/// A PX4 mode: main mode and (for AUTO) sub mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Px4Mode {
    pub main: u8,
    pub sub: u8,
}

impl Px4Mode {
    pub const fn auto(sub: u8) -> Self {
        Self {
            main: main::AUTO,
            sub,
        }
    }

    pub const LOITER: Px4Mode = Px4Mode::auto(sub::LOITER);
    pub const TAKEOFF: Px4Mode = Px4Mode::auto(sub::TAKEOFF);
    pub const MISSION: Px4Mode = Px4Mode::auto(sub::MISSION);
    pub const RTL: Px4Mode = Px4Mode::auto(sub::RTL);
    pub const LAND: Px4Mode = Px4Mode::auto(sub::LAND);

    /// HEARTBEAT / SET_MODE `custom_mode`.
    pub fn custom_mode(self) -> u32 {
        (self.main as u32) << 16 | (self.sub as u32) << 24
    }

    pub fn from_custom_mode(custom_mode: u32) -> Self {
        Self {
            main: (custom_mode >> 16) as u8,
            sub: (custom_mode >> 24) as u8,
        }
    }

    /// The mode a commander state shows. On the ground (disarmed or armed)
    /// the vehicle holds still, which is PX4's Hold (AUTO.LOITER), the mode
    /// PX4 itself usually sits in on the ground. The climb to a mission's
    /// start point is part of the mission: `starting_mission` shows it as
    /// AUTO.MISSION, as PX4 flies a mission's take-off item.
    pub fn of(mode: FlightMode, starting_mission: bool) -> Self {
        match mode {
            FlightMode::Standby | FlightMode::Armed | FlightMode::Hold => Self::LOITER,
            FlightMode::Takeoff if starting_mission => Self::MISSION,
            FlightMode::Takeoff => Self::TAKEOFF,
            FlightMode::Mission => Self::MISSION,
            FlightMode::Land => Self::LAND,
            FlightMode::ReturnToLaunch => Self::RTL,
        }
    }

    /// PX4's name (QGC's spelling), for STATUSTEXT.
    pub fn name(self) -> String {
        let main = match self.main {
            main::MANUAL => "MANUAL",
            main::ALTCTL => "ALTCTL",
            main::POSCTL => "POSCTL",
            main::AUTO => "AUTO",
            main::ACRO => "ACRO",
            main::OFFBOARD => "OFFBOARD",
            main::STABILIZED => "STABILIZED",
            m => return format!("main mode {m}"),
        };
        if self.main != main::AUTO {
            return main.into();
        }
        match self.sub {
            sub::READY => "AUTO.READY".into(),
            sub::TAKEOFF => "AUTO.TAKEOFF".into(),
            sub::LOITER => "AUTO.LOITER".into(),
            sub::MISSION => "AUTO.MISSION".into(),
            sub::RTL => "AUTO.RTL".into(),
            sub::LAND => "AUTO.LAND".into(),
            s => format!("AUTO sub mode {s}"),
        }
    }

    /// The MAVLink standard mode this is, for CURRENT_MODE/AVAILABLE_MODES.
    pub fn standard(self) -> MavStandardMode {
        match self {
            Self::MISSION => MavStandardMode::MAV_STANDARD_MODE_MISSION,
            Self::RTL => MavStandardMode::MAV_STANDARD_MODE_SAFE_RECOVERY,
            Self::LAND => MavStandardMode::MAV_STANDARD_MODE_LAND,
            Self::TAKEOFF => MavStandardMode::MAV_STANDARD_MODE_TAKEOFF,
            _ => MavStandardMode::MAV_STANDARD_MODE_NON_STANDARD,
        }
    }

    /// A standard mode as the PX4 mode that performs it here.
    pub fn of_standard(m: MavStandardMode) -> Option<Self> {
        Some(match m {
            MavStandardMode::MAV_STANDARD_MODE_MISSION => Self::MISSION,
            MavStandardMode::MAV_STANDARD_MODE_SAFE_RECOVERY => Self::RTL,
            MavStandardMode::MAV_STANDARD_MODE_LAND => Self::LAND,
            MavStandardMode::MAV_STANDARD_MODE_TAKEOFF => Self::TAKEOFF,
            _ => return None,
        })
    }
}

/// The modes a ground station can ask for (AVAILABLE_MODES), in order.
pub const AVAILABLE: [Px4Mode; 5] = [
    Px4Mode::LOITER,
    Px4Mode::TAKEOFF,
    Px4Mode::MISSION,
    Px4Mode::RTL,
    Px4Mode::LAND,
];

/// What a mode request asks the commander to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModeRequest {
    Hold,
    Takeoff,
    Mission,
    ReturnToLaunch,
    Land,
}

/// Why a mode request cannot be decoded into something this vehicle does.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ModeError {
    #[error("mode parameters must be whole numbers 0..255, got {0}")]
    BadNumber(String),
    #[error("base mode {0} asks for no mode (no CUSTOM_MODE, AUTO or MANUAL_INPUT flag)")]
    NoMode(u8),
    #[error("{0} is not available: no manual or offboard control from a GCS on this vehicle")]
    Unavailable(String),
    #[error("{0} is not a PX4 mode")]
    Unknown(String),
}

impl ModeRequest {
    /// Decode a PX4 mode.
    pub fn of(mode: Px4Mode) -> Result<Self, ModeError> {
        Ok(match mode {
            Px4Mode::LOITER => Self::Hold,
            Px4Mode::TAKEOFF => Self::Takeoff,
            Px4Mode::MISSION => Self::Mission,
            // PX4's commander: AUTO with no sub mode is AUTO.MISSION.
            Px4Mode {
                main: main::AUTO,
                sub: 0,
            } => Self::Mission,
            Px4Mode::RTL => Self::ReturnToLaunch,
            Px4Mode::LAND => Self::Land,
            // Real PX4 modes this vehicle has no use for: stick modes (no
            // RC), OFFBOARD (the service itself is the offboard computer),
            // AUTO.READY.
            Px4Mode {
                main: main::AUTO,
                sub: sub::READY,
            } => return Err(ModeError::Unavailable(mode.name())),
            Px4Mode { main: m, .. }
                if (main::MANUAL..=main::STABILIZED).contains(&m) && m != main::AUTO =>
            {
                return Err(ModeError::Unavailable(mode.name()))
            }
            _ => return Err(ModeError::Unknown(mode.name())),
        })
    }

    /// MAV_CMD_DO_SET_MODE: param1 base mode, param2 main mode, param3 sub
    /// mode (floats holding small whole numbers).
    pub fn of_command(p1: f32, p2: f32, p3: f32) -> Result<Self, ModeError> {
        let byte = |v: f32| {
            ((0.0..=255.0).contains(&v) && v.fract() == 0.0)
                .then_some(v as u8)
                .ok_or_else(|| ModeError::BadNumber(format!("{v}")))
        };
        let (base, main, sub) = (byte(p1)?, byte(p2)?, byte(p3)?);
        Self::of_base_custom(base, Px4Mode { main, sub })
    }

    /// SET_MODE: base mode and the packed custom mode.
    pub fn of_set_mode(base: MavModeFlag, custom_mode: u32) -> Result<Self, ModeError> {
        Self::of_base_custom(base.bits(), Px4Mode::from_custom_mode(custom_mode))
    }

    fn of_base_custom(base: u8, mode: Px4Mode) -> Result<Self, ModeError> {
        if base & MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() != 0 {
            return Self::of(mode);
        }
        Self::of(Self::base_only(base)?)
    }

    /// A base mode without CUSTOM_MODE_ENABLED, as PX4's commander reads
    /// it (DO_SET_MODE, "use base mode"), flags tested in its order: AUTO
    /// is AUTO.MISSION (MAVProxy's `mode 4` sends base 4 alone); with
    /// MANUAL_INPUT, GUIDED is POSCTL, STABILIZE is STABILIZED, else
    /// MANUAL. PX4 ACKs a base mode with none of these flags ACCEPTED and
    /// changes nothing; here it is refused, as it asks for nothing.
    fn base_only(base: u8) -> Result<Px4Mode, ModeError> {
        let has = |flag: MavModeFlag| base & flag.bits() != 0;
        let main = if has(MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED) {
            return Ok(Px4Mode::MISSION);
        } else if !has(MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED) {
            return Err(ModeError::NoMode(base));
        } else if has(MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED) {
            main::POSCTL
        } else if has(MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED) {
            main::STABILIZED
        } else {
            main::MANUAL
        };
        Ok(Px4Mode { main, sub: 0 })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn custom_mode_packs_main_and_sub_as_px4_does() {
        // PX4 AUTO.MISSION heartbeats custom_mode 0x0404_0000.
        assert_eq!(Px4Mode::MISSION.custom_mode(), 0x0404_0000);
        assert_eq!(Px4Mode::RTL.custom_mode(), 0x0504_0000);
        assert_eq!(
            Px4Mode {
                main: main::POSCTL,
                sub: 0
            }
            .custom_mode(),
            0x0003_0000
        );
        for m in AVAILABLE {
            assert_eq!(Px4Mode::from_custom_mode(m.custom_mode()), m);
        }
    }

    #[test]
    fn every_commander_state_has_a_px4_mode_that_asks_for_it_back() {
        use FlightMode::*;
        for (state, want) in [
            (Standby, Px4Mode::LOITER),
            (Armed, Px4Mode::LOITER),
            (Takeoff, Px4Mode::TAKEOFF),
            (Mission, Px4Mode::MISSION),
            (Hold, Px4Mode::LOITER),
            (Land, Px4Mode::LAND),
            (ReturnToLaunch, Px4Mode::RTL),
        ] {
            assert_eq!(Px4Mode::of(state, false), want, "{state:?}");
            assert!(AVAILABLE.contains(&want));
        }
        assert_eq!(Px4Mode::of(Takeoff, true), Px4Mode::MISSION);
    }

    #[test]
    fn do_set_mode_is_decoded_the_px4_way() {
        // MAVSDK: base 129 (custom | safety armed), main 4 AUTO, sub mode.
        assert_eq!(
            ModeRequest::of_command(129.0, 4.0, 4.0),
            Ok(ModeRequest::Mission)
        );
        assert_eq!(
            ModeRequest::of_command(129.0, 4.0, 5.0),
            Ok(ModeRequest::ReturnToLaunch)
        );
        assert_eq!(
            ModeRequest::of_command(1.0, 4.0, 3.0),
            Ok(ModeRequest::Hold)
        );
        assert_eq!(
            ModeRequest::of_command(1.0, 4.0, 6.0),
            Ok(ModeRequest::Land)
        );
        assert_eq!(
            ModeRequest::of_command(1.0, 4.0, 2.0),
            Ok(ModeRequest::Takeoff)
        );
        // Main mode 4 with no sub mode: PX4's commander flies the mission.
        assert_eq!(
            ModeRequest::of_command(1.0, 4.0, 0.0),
            Ok(ModeRequest::Mission)
        );
        assert!(matches!(
            ModeRequest::of_command(1.0, 4.0, 7.0),
            Err(ModeError::Unknown(_))
        ));
        assert!(matches!(
            ModeRequest::of_command(1.0, 3.0, 0.0),
            Err(ModeError::Unavailable(n)) if n == "POSCTL"
        ));
        assert!(matches!(
            ModeRequest::of_command(1.0, 6.0, 0.0),
            Err(ModeError::Unavailable(n)) if n == "OFFBOARD"
        ));
        assert!(matches!(
            ModeRequest::of_command(1.0, 9.0, 0.0),
            Err(ModeError::Unknown(_))
        ));
        // Base modes that ask for no mode (armed, test, guided or stabilize
        // without manual input); the custom fields are then not read.
        for base in [0.0, 128.0, 2.0, 8.0, 16.0] {
            assert!(matches!(
                ModeRequest::of_command(base, 4.0, 4.0),
                Err(ModeError::NoMode(_))
            ));
        }
        for bad in [f32::NAN, -1.0, 4.5, 256.0, f32::INFINITY] {
            assert!(
                matches!(
                    ModeRequest::of_command(1.0, bad, 4.0),
                    Err(ModeError::BadNumber(_))
                ),
                "{bad}"
            );
        }
    }

    #[test]
    fn base_mode_without_custom_flag_means_what_it_means_to_px4() {
        // MAVProxy `mode 4`: base 4 (AUTO_ENABLED), params 2 and 3 zero.
        assert_eq!(
            ModeRequest::of_command(4.0, 0.0, 0.0),
            Ok(ModeRequest::Mission)
        );
        // MAV_MODE_AUTO_ARMED (220) has AUTO among others: AUTO wins.
        assert_eq!(
            ModeRequest::of_command(220.0, 6.0, 0.0),
            Ok(ModeRequest::Mission)
        );
        for (base, name) in [
            (64.0, "MANUAL"),     // MAV_MODE_MANUAL_DISARMED
            (80.0, "STABILIZED"), // MAV_MODE_STABILIZE_DISARMED
            (88.0, "POSCTL"),     // MAV_MODE_GUIDED_DISARMED (guided + stabilize)
            (192.0, "MANUAL"),    // MAV_MODE_MANUAL_ARMED
        ] {
            assert_eq!(
                ModeRequest::of_command(base, 0.0, 0.0),
                Err(ModeError::Unavailable(name.into())),
                "{base}"
            );
        }
        assert_eq!(
            ModeRequest::of_set_mode(MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED, 0),
            Ok(ModeRequest::Mission)
        );
    }

    #[test]
    fn set_mode_message_decodes_the_packed_custom_mode() {
        let base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        assert_eq!(
            ModeRequest::of_set_mode(base, Px4Mode::LAND.custom_mode()),
            Ok(ModeRequest::Land)
        );
        assert_eq!(
            ModeRequest::of_set_mode(base, Px4Mode::LOITER.custom_mode()),
            Ok(ModeRequest::Hold)
        );
        assert!(ModeRequest::of_set_mode(MavModeFlag::empty(), 0x0404_0000).is_err());
    }
}
