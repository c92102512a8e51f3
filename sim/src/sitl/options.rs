//! What the SITL is started with: the options, the home, the telemetry
//! rates and the stall to inject.

use std::path::PathBuf;
use std::time::Duration;

use morphlink_vehicle::Vehicle;

use crate::fc::FcConfig;
use crate::link::Endpoint;
use crate::plant::PlantState;
use crate::PlantConfig;

/// The vehicle's home: local NED origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Home {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
}

impl Default for Home {
    /// PX4 SITL's default home.
    fn default() -> Self {
        Self {
            lat_deg: 47.397742,
            lon_deg: 8.545594,
            alt_m: 488.0,
        }
    }
}

/// Telemetry rates, Hz (each is rounded to a whole number of physics steps).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rates {
    pub attitude: f64,
    pub position: f64,
    pub imu: f64,
    pub actuator: f64,
}

impl Default for Rates {
    fn default() -> Self {
        Self {
            attitude: 250.0,
            position: 50.0,
            imu: 250.0,
            actuator: 50.0,
        }
    }
}

/// Everything the SITL is started with.
#[derive(Debug, Clone)]
pub struct SitlOptions {
    pub fc: Endpoint,
    pub vehicle: Vehicle,
    pub plant: PlantConfig,
    pub fc_config: FcConfig,
    pub home: Home,
    pub lockstep: bool,
    /// Wall-clock pacing: simulated seconds per wall second (ignored in lockstep).
    pub speed: f64,
    pub loss: f64,
    /// Added to every incoming message before the FC sees it, s (simulated).
    pub latency: f64,
    pub seed: u64,
    pub truth_log: Option<PathBuf>,
    pub rates: Rates,
    /// FC control rate, Hz.
    pub control_rate: f64,
    /// Time constant (s) of the FC's state estimator, which runs at every
    /// physics step on the noisy sensors; ATTITUDE and LOCAL_POSITION_NED
    /// report its estimate, as a real autopilot reports its EKF's.
    /// `None`: the raw sensor readings are reported.
    pub estimator_time_constant: Option<f64>,
    /// Stop after this much simulated time, s.
    pub duration: Option<f64>,
    /// Lockstep: re-send the state after this long without the step's setpoint.
    pub lockstep_resend: Duration,
    pub system_id: u8,
    pub component_id: u8,
    /// Start from this state instead of at rest on the ground (the FC still
    /// starts disarmed).
    pub initial_state: Option<PlantState>,
    /// Fault injection: the link goes silent for a while (none by default).
    pub stall: Option<Stall>,
}

/// A stall of the FC's telemetry: from `at` s (simulated) after the FC is
/// first armed (so a mission flown in lockstep meets it at the same point
/// however long its upload took), for `duration` s, nothing is sent (state, heartbeat, STATUSTEXT: those wait), while the
/// plant and the FC fly on. Lockstep cannot wait for a client that hears
/// nothing, so a stall is flown at real-time pace, as a real one would be.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stall {
    pub at: f64,
    pub duration: f64,
}

impl Stall {
    /// `T:D` (seconds).
    pub fn parse(s: &str) -> Result<Stall, String> {
        let bad = || format!("stall `{s}`: expected T:D, seconds, T ≥ 0, D > 0");
        let (t, d) = s.split_once(':').ok_or_else(bad)?;
        let (at, duration) = (
            t.trim().parse().map_err(|_| bad())?,
            d.trim().parse().map_err(|_| bad())?,
        );
        let ok = |v: f64| v.is_finite() && v >= 0.0;
        if !(ok(at) && ok(duration) && duration > 0.0) {
            return Err(bad());
        }
        Ok(Stall { at, duration })
    }

    pub(super) fn covers(&self, t: f64) -> bool {
        t >= self.at && t < self.at + self.duration
    }
}

impl SitlOptions {
    pub fn new(fc: Endpoint, vehicle: Vehicle) -> Self {
        Self {
            fc,
            vehicle,
            plant: PlantConfig::default(),
            fc_config: FcConfig::default(),
            home: Home::default(),
            lockstep: false,
            speed: 1.0,
            loss: 0.0,
            latency: 0.0,
            seed: 0,
            truth_log: None,
            rates: Rates::default(),
            control_rate: 250.0,
            estimator_time_constant: Some(0.2),
            duration: None,
            lockstep_resend: Duration::from_millis(10),
            system_id: 1,
            component_id: 1,
            initial_state: None,
            stall: None,
        }
    }
}
