//! Missions in the core: an upload is planned (from hover, or in flight
//! from the reference state at a take-over time: `replan`), answered and
//! held; a mission start flies to the start point, then the plan; progress
//! reports the legs reached and ends the mission as it says.
//!
//! An upload from hover is answered with the first timing that keeps every
//! limit (`--timing first`: a few QP solves), so no ground station waits on
//! the full timing for its MISSION_ACK; the held plan's timing is then
//! improved off the control path (`improve`), and a mission start waits at
//! the start point for it, so the plan flown is the full timing's.

use mavlink::dialects::common::{MavMissionResult, MISSION_ITEM_REACHED_DATA};
use num_traits::FromPrimitive;

use super::commander::Refusal;
use super::improve::summary;
use super::*;
use crate::control::Estimate;
use crate::gcs::mission_protocol::MissionEvent;
use crate::mission::{Mission, MissionItem, MissionLimits};
use crate::planner::{self, Plan, PlanError, PlanProgress, StartState, TimingMethod};
use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, Ordering};

/// A validated and planned mission.
#[derive(Debug)]
pub struct Planned {
    pub mission: Mission,
    pub plan: Plan,
    /// Index of `plan.legs[0]` among the whole mission's legs (> 0 for a
    /// plan of the rest of a mission, started at a later leg).
    pub first_leg: usize,
    /// The planner settings it was made with: the rest of the mission is
    /// planned with the same ones.
    pub cfg: PlannerConfig,
}

/// A mission start under way: the vehicle flies to the start point while
/// the plan to fly from there is made (`plan` is `None` until it is in).
#[derive(Debug)]
pub struct Starting {
    pub id: u64,
    pub plan: Option<Arc<Planned>>,
    /// The held plan whose improved timing this start waits for (`plan`
    /// is `None` until it is in).
    pub awaits: Option<Arc<Planned>>,
    /// Since when (wall time) the vehicle has waited at the start point.
    pub waiting_since: Option<Duration>,
}

pub type PlanResult = Result<Arc<Planned>, (MavMissionResult, String)>;

/// Where a planning job starts.
#[derive(Debug, Clone)]
pub enum PlanStart {
    /// The mission's own start, in hover (on the ground, or not in mission).
    Hover,
    /// In mission: from the reference `traj` at its time `at`, where the
    /// new plan takes over.
    InFlight {
        traj: Arc<Trajectory>,
        at: f64,
        state: StartState,
    },
    /// Mission start `id` at leg `leg` > 0 of the held mission: its legs
    /// from `leg` on, from hover (`state`) at that leg's start point. A
    /// plan's legs pass their waypoints at speed, so entering one mid-way
    /// from rest would step the reference.
    Resume {
        id: u64,
        leg: usize,
        state: StartState,
    },
    /// The held plan `of`, answered with its first clean timing: the same
    /// legs from the same start, with the full automatic timing (stopped
    /// once `cancel` is set: `of` was replaced).
    Improve {
        of: Arc<Planned>,
        cancel: Arc<AtomicBool>,
    },
    /// In mission: the rest of the flown plan `of` (taken over in flight
    /// with its first timing), its legs from `leg` on with the full
    /// timing, from the reference `traj` at its time `at` (where that leg
    /// starts: `refine`); stopped once `cancel` is set.
    Refine {
        of: Arc<Planned>,
        traj: Arc<Trajectory>,
        at: f64,
        state: StartState,
        leg: usize,
        cancel: Arc<AtomicBool>,
    },
}

/// One upload being planned.
#[derive(Debug, Clone)]
pub struct PlanJob {
    pub items: Vec<MissionItem>,
    pub start: PlanStart,
    /// Planning attempts made for this upload (in-flight ones that came too
    /// late are retried).
    pub attempt: u32,
    /// Plan with the first timing that keeps every limit (the answer to an
    /// upload; its timing is improved afterwards: `improve`, `refine`).
    pub first: bool,
}

/// A finished planning job.
#[derive(Debug)]
pub struct PlanDone {
    pub job: PlanJob,
    pub res: PlanResult,
    /// The planner refused it from its start state (the mission itself is
    /// valid): in flight, another take-over instant may plan.
    pub planner_refused: bool,
}

/// An upload refused: the MISSION_ACK code, the STATUSTEXT, and whether the
/// planner refused it (see [`PlanDone::planner_refused`]).
#[derive(Debug)]
struct Refused {
    code: MavMissionResult,
    reason: String,
    planner: bool,
}

impl From<(MavMissionResult, String)> for Refused {
    fn from((code, reason): (MavMissionResult, String)) -> Self {
        Refused {
            code,
            reason,
            planner: false,
        }
    }
}

impl Core {
    /// MISSION_START: `first_item` (param1) ≥ 1 starts at that item, as
    /// DO_SET_MISSION_CURRENT then start would; 0 (or NaN, unset) at the
    /// current item. Flies to the start leg's start point, then its plan.
    pub(super) fn mission_start(&mut self, first_item: f32) -> Result<(), Refusal> {
        let planned = self.planned.clone().ok_or(Refusal::NoPlan)?;
        let n_items = self.mp.mission().len();
        let item = if first_item == 0.0 || first_item.is_nan() {
            None
        } else if first_item >= 1.0 && first_item.fract() == 0.0 && (first_item as usize) < n_items
        {
            Some(first_item as u16)
        } else {
            return Err(Refusal::Other(format!(
                "first item {first_item} is not in the mission (items 0..{})",
                n_items.saturating_sub(1)
            )));
        };
        // The leg that flies to (or after) the item; the current item may
        // lie past the last leg (a landing that ended the mission): from
        // the start then.
        let leg = planned
            .plan
            .legs
            .iter()
            .position(|l| l.item >= item.unwrap_or(self.mp.current()));
        let leg = match (leg, item) {
            (Some(l), _) => l,
            (None, None) => 0,
            (None, Some(i)) => {
                return Err(Refusal::Other(format!("item {i} has no leg to fly")));
            }
        };
        match self.mode {
            FlightMode::Standby => return Err(Refusal::NotArmed),
            FlightMode::Mission => return Err(Refusal::Already("in mission")),
            _ => {}
        }
        // The move to the start begins at rest where the vehicle is: begun
        // at speed (just after a hold from mission speed) it overshoots by
        // metres and trips FS_TRACK_ERR. Refused until the vehicle is still.
        let speed = self.fc.position.as_ref().map_or(0.0, |(p, _)| {
            Vector3::new(p.vx as f64, p.vy as f64, p.vz as f64).norm()
        });
        if speed > MAX_START_SPEED {
            return Err(Refusal::Other(format!(
                "moving at {speed:.1} m/s: start the mission once stopped in hold"
            )));
        }
        let pos = self.fc_pos().ok_or(Refusal::NoFcState)?;
        // A take-off-only mission has no leg: its plan is a hover at the start.
        let lp = planned.plan.legs.get(leg).copied();
        let start = match lp {
            Some(lp) if leg > 0 => lp.from,
            _ => planned.plan.trajectory.position(0.0),
        };
        let xy = ((start.x - pos.x).powi(2) + (start.y - pos.y).powi(2)).sqrt();
        if self.mode == FlightMode::Armed && xy > 1.0 {
            return Err(Refusal::Other(format!(
                "mission starts {xy:.1} m from the vehicle: move it under the start first"
            )));
        }
        // The arm the plan has there (a corridor leg needs a short one).
        let arm = planned
            .plan
            .trajectory
            .arm(lp.filter(|_| leg > 0).map_or(0.0, |l| l.t_start));
        self.start_id += 1;
        let id = self.start_id;
        self.takeoff_to(start, arm, After::Mission { id })?;
        // Only a plan made from hover can be entered from rest, and only at
        // its start: any other start is planned again, from hover there.
        let s0 = replan::state_at(&planned.plan.trajectory, 0.0);
        let at_rest = leg == 0 && s0.vel.norm() < 1e-6 && s0.acc.norm() < 1e-6;
        // A plan whose timing is still being improved is flown once the
        // improvement is in (or has failed), so the plan flown never depends
        // on how fast the machine planned.
        let improving = self
            .improving
            .as_ref()
            .is_some_and(|i| Arc::ptr_eq(&i.of, &planned));
        let awaits = (at_rest && improving).then(|| planned.clone());
        let plan = if at_rest {
            (!improving).then(|| planned.clone())
        } else {
            let job = PlanJob {
                items: planned.mission.items.clone(),
                start: PlanStart::Resume {
                    id,
                    leg,
                    state: StartState::hover(start, arm),
                },
                attempt: 0,
                first: false,
            };
            self.spawn_plan(job, planned.mission.home, planned.cfg.clone());
            None
        };
        self.starting = Some(Starting {
            id,
            plan,
            awaits,
            waiting_since: None,
        });
        let item = lp.map_or(self.mp.current(), |l| l.item);
        if self.mp.set_current(item) {
            let m = self.mission_current();
            self.send_gcs(&m);
        }
        self.text(
            MavSeverity::MAV_SEVERITY_INFO,
            "Mission: to the start point",
        );
        Ok(())
    }

    /// Fly the plan `p` from its t = 0 at FC time `t` (the vehicle hovers
    /// at its start).
    pub(super) fn start_plan(&mut self, p: Arc<Planned>, t: f64) {
        self.starting = None;
        self.next_leg = 0;
        self.fly(
            FlightMode::Mission,
            p.plan.trajectory.clone(),
            t,
            After::Hold,
        );
        self.guard_corridors(&p);
        self.active = Some(p);
        self.text(MavSeverity::MAV_SEVERITY_INFO, "Mission started");
    }

    /// The governor guards the corridor entrances of the plan flown (in
    /// the plan's time, the reference's while it is flown).
    fn guard_corridors(&mut self, p: &Planned) {
        let entrances: Vec<f64> = p
            .plan
            .legs
            .iter()
            .filter(|l| l.corridor.is_some())
            .map(|l| l.t_start)
            .collect();
        self.set_entrances(&entrances);
    }

    /// The plan of a mission start at a later leg is in: flown once the
    /// vehicle is at the start point; a failure aborts the start (hold).
    fn on_resume_planned(&mut self, id: u64, res: PlanResult) {
        let waiting = self.starting.as_ref().is_some_and(|s| s.id == id)
            && self
                .reference
                .as_ref()
                .is_some_and(|r| r.after == After::Mission { id });
        if !waiting {
            tracing::info!("plan for mission start {id} no longer wanted");
            return;
        }
        match res {
            Ok(p) => {
                if let Some(s) = self.starting.as_mut() {
                    s.plan = Some(p);
                }
            }
            Err((_, reason)) => {
                self.starting = None;
                self.hold_here();
                self.text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("Mission start aborted, holding: {reason}"),
                );
            }
        }
    }

    pub(super) fn mission_events(&mut self, events: Vec<MissionEvent>) {
        for e in events {
            match e {
                MissionEvent::UploadComplete { items, .. } => self.plan_upload(items, 0),
                MissionEvent::MissionCleared { .. } => {
                    self.drop_improvement();
                    self.planned = None;
                    self.text(MavSeverity::MAV_SEVERITY_INFO, "Mission cleared");
                }
                MissionEvent::UploadFailed { reason, .. } => {
                    tracing::info!("upload failed: {reason}");
                }
                MissionEvent::MissionReplaced { .. } | MissionEvent::CurrentChanged { .. } => {}
            }
        }
    }

    /// Plan an upload for the flight as it is now: in mission, from the
    /// reference state a margin ahead (where the new plan will take over);
    /// otherwise from the mission's own start in hover.
    fn plan_upload(&mut self, items: Vec<MissionItem>, attempt: u32) {
        let start = match (&self.reference, self.mode) {
            (Some(r), FlightMode::Mission) if self.active.is_some() => {
                // In the reference's time: a governor hold meanwhile only
                // moves the take-over later.
                let margin = replan::margin(self.first_wall_s, self.fc_rate, attempt);
                let at = self.ref_time(r) + margin;
                PlanStart::InFlight {
                    traj: r.traj.clone(),
                    at,
                    state: replan::state_at(&r.traj, at),
                }
            }
            _ => PlanStart::Hover,
        };
        // Answered with the first timing, in flight as from hover: in
        // flight it takes over within a few control periods.
        let job = PlanJob {
            items,
            start,
            attempt,
            first: true,
        };
        let home = match self.home.get() {
            Some(h) => h,
            None if home::needs_home(&job.items) => {
                self.finish(
                    Err((
                        MavMissionResult::MAV_MISSION_DENIED,
                        "mission refused: global frames need home, not known yet \
                     (no global position from the FC; or give --home)"
                            .into(),
                    )),
                    false,
                );
                return;
            }
            // Local frames only: home is not used.
            None => GeoPoint::DEFAULT_HOME,
        };
        let cfg = PlannerConfig {
            mu_r: self.param("PLN_MU_R") as f64,
            mu_l: self.param("PLN_MU_L") as f64,
            degree: self.param("PLN_DEGREE") as usize,
            ..PlannerConfig::default()
        };
        self.replan_pending = matches!(job.start, PlanStart::InFlight { .. });
        self.spawn_plan(job, home, cfg);
    }

    /// Ask the shell to plan `job` off the control path (a long solve
    /// never stalls the control loop); the result comes back to
    /// [`Self::on_planned`].
    fn spawn_plan(&mut self, job: PlanJob, home: GeoPoint, cfg: PlannerConfig) {
        self.out.push(Effect::Plan(PlanRequest { job, home, cfg }));
    }

    pub(super) fn on_planned(&mut self, done: PlanDone) {
        let PlanDone {
            job,
            res,
            planner_refused,
        } = done;
        // Wall times, first and full timing: the take-over margin of the
        // next upload in flight, and the lead of its re-timing.
        if let Ok(p) = &res {
            let wall = p.plan.stats.plan_time_ms / 1000.0;
            if job.first {
                self.first_wall_s = wall;
            } else {
                self.plan_wall_s = wall;
            }
        }
        // Not an upload: nothing to acknowledge, no re-planning pending.
        match &job.start {
            PlanStart::Resume { id, .. } => {
                self.on_resume_planned(*id, res);
                return;
            }
            PlanStart::Improve { of, .. } => {
                self.on_improved(of, res);
                return;
            }
            PlanStart::Refine { .. } => {
                self.on_refined(job, res);
                return;
            }
            _ => {}
        }
        self.replan_pending = false;
        // Does the result still fit the flight? A hover plan does unless a
        // mission started meanwhile; an in-flight one only while the same
        // reference is flown and its take-over time is still ahead.
        let in_mission = self.mode == FlightMode::Mission && self.active.is_some();
        let fits = match &job.start {
            PlanStart::Hover => !in_mission,
            PlanStart::Resume { .. } | PlanStart::Improve { .. } | PlanStart::Refine { .. } => {
                false
            }
            PlanStart::InFlight { traj, at, .. } => {
                in_mission
                    && self
                        .reference
                        .as_ref()
                        .is_some_and(|r| Arc::ptr_eq(&r.traj, traj) && self.ref_time(r) < *at)
            }
        };
        // The planner found no plan from this take-over state (the first
        // leg of a plan from a moving start is the hardest to time: braking
        // from speed, an arm still moving): a later take-over instant is
        // tried before the upload is refused. A mission refused for itself
        // stands whatever the flight does.
        let in_flight = matches!(job.start, PlanStart::InFlight { .. });
        if planner_refused && in_flight && in_mission && job.attempt + 1 < replan::MAX_ATTEMPTS {
            if let Err((_, reason)) = &res {
                tracing::info!("not planned from this take-over ({reason}), trying a later one");
            }
            self.plan_upload(job.items, job.attempt + 1);
            return;
        }
        // A plan that no longer fits is made again for the flight as it is
        // now.
        if res.is_ok() && !fits {
            if job.attempt + 1 < replan::MAX_ATTEMPTS {
                tracing::info!("plan result too late for the flight, planning again");
                self.plan_upload(job.items, job.attempt + 1);
                return;
            }
            let res = Err((
                MavMissionResult::MAV_MISSION_ERROR,
                format!(
                    "mission refused: not planned in time to take over (after {} tries)",
                    replan::MAX_ATTEMPTS
                ),
            ));
            self.finish(res, false);
            return;
        }
        let takeover = match (&res, &job.start) {
            (Ok(p), PlanStart::InFlight { at, .. }) => Some((p.clone(), *at)),
            _ => None,
        };
        // A first timing of legs the mission leaves open is improved next:
        // held, the whole plan; taken over in flight, the rest from a leg
        // far enough ahead.
        let open = |p: &Planned| p.mission.legs.iter().any(|l| l.duration.is_none());
        let improve = match (&res, &job.start) {
            (Ok(p), PlanStart::Hover) if job.first && open(p) => Some(p.clone()),
            _ => None,
        };
        let refine = match &takeover {
            Some((p, at)) if job.first => self.refine_leg(p, *at),
            _ => None,
        };
        self.finish(res, improve.is_some() || refine.is_some());
        if let Some((p, at)) = takeover {
            self.take_over(p.clone(), at);
            if let Some(k) = refine {
                self.refine(p, k, 0);
            }
        }
        if let Some(p) = improve {
            self.improve(p);
        }
    }

    /// Answer the upload (MISSION_ACK, STATUSTEXT) and hold its mission
    /// (its timing still being improved, or not).
    fn finish(&mut self, res: PlanResult, improving: bool) {
        let decision = res.as_ref().map(|_| ()).map_err(|e| e.clone());
        match self.mp.finish_upload(decision) {
            Ok(out) => {
                self.deliver(&out);
                self.mission_events(out.events);
            }
            Err(e) => {
                tracing::warn!("plan result without an upload: {e}");
                return;
            }
        }
        if let Ok(p) = res {
            let mut text = summary(&p);
            if improving {
                text.push_str("; improving its timing");
            }
            self.text(MavSeverity::MAV_SEVERITY_INFO, &text);
            // Items accepted that do nothing here (DO_SET_SERVO …): said once.
            for w in &p.mission.warnings {
                tracing::warn!("mission {w}");
                self.text(MavSeverity::MAV_SEVERITY_WARNING, &w.to_string());
            }
            self.drop_improvement();
            self.planned = Some(p);
        }
    }

    /// The plan `p` (t = 0 at reference time `at`, started from the
    /// reference state there) takes over the mission being flown: the
    /// reference becomes the old one up to `at`, then `p`'s.
    fn take_over(&mut self, p: Arc<Planned>, at: f64) {
        let Some(now) = self.splice_in(&p, at) else {
            return;
        };
        self.drop_refinement();
        if let Some(first) = p.plan.legs.first() {
            if self.mp.set_current(first.item) {
                let m = self.mission_current();
                self.send_gcs(&m);
            }
        }
        self.active = Some(p);
        self.next_leg = 0;
        self.text(
            MavSeverity::MAV_SEVERITY_INFO,
            &format!("New mission takes over in {:.2} s", -now),
        );
    }

    /// The reference becomes the one flown up to its time `at`, then `p`'s
    /// trajectory (whose t = 0 is there), in `p`'s time; the governor
    /// guards `p`'s entrances. Now in `p`'s time (< 0: before `at`).
    pub(super) fn splice_in(&mut self, p: &Planned, at: f64) -> Option<f64> {
        let old = self.reference.clone()?;
        let now = self.ref_time(&old) - at;
        let traj = replan::splice(&old.traj, at, now, &p.plan.trajectory);
        self.reference = Some(Reference {
            traj: Arc::new(traj),
            offset: self.fc_time() - now,
            after: After::Hold,
        });
        self.guard_corridors(p);
        Some(now)
    }

    /// In a mission: legs reached, and its end once the plan has settled
    /// (not while a re-plan is pending: the mission flown holds its last
    /// point until the result is in).
    pub(super) fn mission_progress(&mut self, tr: f64, r: &Reference, est: &Estimate) {
        if let Some(p) = self.active.clone() {
            while let Some(leg) = p.plan.legs.get(self.next_leg) {
                if tr < leg.t_end {
                    break;
                }
                self.send_gcs(&MavMessage::MISSION_ITEM_REACHED(
                    MISSION_ITEM_REACHED_DATA { seq: leg.item },
                ));
                self.next_leg += 1;
                let next = p
                    .plan
                    .legs
                    .get(self.next_leg)
                    .map_or(leg.item + 1, |l| l.item);
                if self.mp.set_current(next) {
                    let m = self.mission_current();
                    self.send_gcs(&m);
                }
            }
            if tr >= r.traj.end_time() + SETTLE_S && !self.replan_pending {
                use crate::mission::Ending;
                match p.mission.ending {
                    Ending::Hover => {
                        self.mode = FlightMode::Hold;
                        self.text(MavSeverity::MAV_SEVERITY_INFO, "Mission complete: holding");
                        // A MISSION_START now flies the mission again
                        // from its start (as on PX4 and ArduPilot), so
                        // that is the current item; DO_SET_MISSION_CURRENT
                        // or param1 can still choose another.
                        let first = self.planned.as_ref().and_then(|h| h.plan.legs.first());
                        if first.is_some_and(|l| self.mp.set_current(l.item)) {
                            let m = self.mission_current();
                            self.send_gcs(&m);
                        }
                    }
                    Ending::Land { .. } => {
                        self.text(MavSeverity::MAV_SEVERITY_INFO, "Mission complete");
                        self.land_from(est.pos);
                    }
                    Ending::ReturnToLaunch { .. } => {
                        self.text(MavSeverity::MAV_SEVERITY_INFO, "Mission complete");
                        let _ = self.return_to_launch();
                    }
                }
            }
        }
    }
}

/// Run a planning request (blocking: the shell calls it on a worker).
pub(super) fn run_plan(vehicle: &Vehicle, req: PlanRequest) -> PlanDone {
    let PlanRequest { job, home, cfg } = req;
    let run_cfg = PlannerConfig {
        timing: if job.first {
            TimingMethod::First
        } else {
            cfg.timing
        },
        ..cfg.clone()
    };
    let (from, first_leg) = match &job.start {
        PlanStart::Hover | PlanStart::Improve { .. } => (None, 0),
        PlanStart::InFlight { state, .. } => (Some(*state), 0),
        PlanStart::Resume { state, leg, .. } => (Some(*state), *leg),
        PlanStart::Refine { state, leg, of, .. } => (Some(*state), of.first_leg + *leg),
    };
    // An improvement stops at its next trial once its plan is replaced.
    let cancel = match &job.start {
        PlanStart::Improve { cancel, .. } | PlanStart::Refine { cancel, .. } => {
            Some(cancel.clone())
        }
        _ => None,
    };
    let mut progress = |_| match &cancel {
        Some(c) if c.load(Ordering::Relaxed) => ControlFlow::Break(()),
        _ => ControlFlow::Continue(()),
    };
    let res = validate_and_plan(
        vehicle,
        &job.items,
        home,
        &run_cfg,
        from.as_ref(),
        first_leg,
        &mut progress,
    );
    let (res, planner_refused) = match res {
        // Held with the service's settings: the rest of the mission and
        // its improvement are planned with them.
        Ok(p) => (Ok(Arc::new(Planned { cfg, ..p })), false),
        Err(r) => (Err((r.code, r.reason)), r.planner),
    };
    PlanDone {
        job,
        res,
        planner_refused,
    }
}

/// Validate an upload and plan it: `Ok` is the mission to hold, `Err` the
/// MISSION_ACK code and the STATUSTEXT naming the item and the reason.
/// `first_leg` > 0 plans only the legs from that one on (from `in_flight`,
/// a hover at its start point), keeping their item numbers.
fn validate_and_plan(
    vehicle: &Vehicle,
    items: &[MissionItem],
    home: GeoPoint,
    cfg: &PlannerConfig,
    in_flight: Option<&StartState>,
    first_leg: usize,
    progress: &mut dyn FnMut(PlanProgress) -> ControlFlow<()>,
) -> Result<Planned, Refused> {
    crate::gcs::item_check::refuse_infinities(items)?;
    let mission = Mission::from_items_with_home(items, home, &MissionLimits::for_vehicle(vehicle))
        .map_err(|e| {
            let code = MavMissionResult::from_u8(e.mav_result())
                .unwrap_or(MavMissionResult::MAV_MISSION_ERROR);
            (code, format!("mission refused: {}", e.short()))
        })?;
    // In flight the new mission is flown from where the reference will be
    // at the take-over, straight to its first waypoint (its take-off, if
    // any, is not flown again).
    let mut mission = mission;
    if first_leg >= mission.legs.len() && first_leg > 0 {
        return Err((
            MavMissionResult::MAV_MISSION_ERROR,
            format!("mission has no leg {first_leg}"),
        )
            .into());
    }
    mission.legs.drain(..first_leg);
    let start = match in_flight {
        Some(s) => {
            mission.start = s.pos;
            *s
        }
        None => StartState::hover(mission.start, vehicle.arm.nominal),
    };
    if mission.legs.is_empty() && in_flight.is_some() {
        return Err((
            MavMissionResult::MAV_MISSION_INVALID,
            "mission refused: no leg to fly from here (in flight)".into(),
        )
            .into());
    }
    // A take-off-only mission is a hover at its start; a rest after the
    // take-off comes first when flown from the start (rest.rs).
    let plan = if mission.legs.is_empty() {
        rest::hover_plan(vehicle, &start, mission.start_hold)
    } else {
        let plan = planner::plan_with_progress(vehicle, &start, &mission.legs, cfg, progress)
            .map_err(|e| {
                // A corridor narrower than the arms is refused from any
                // start; anything else the planner finds may be the start's.
                let narrow = matches!(e, PlanError::CorridorTooNarrow { .. });
                Refused {
                    code: if narrow {
                        MavMissionResult::MAV_MISSION_INVALID_PARAM1
                    } else {
                        MavMissionResult::MAV_MISSION_INVALID
                    },
                    reason: format!("mission refused: {e}"),
                    planner: !narrow,
                }
            })?;
        match in_flight {
            None => rest::rest_first(plan, mission.start_hold),
            Some(_) => plan,
        }
    };
    Ok(Planned {
        mission,
        plan,
        first_leg,
        cfg: cfg.clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_later_leg_is_planned_from_hover_with_the_arm_the_plan_has_there() {
        let vehicle = Vehicle::paper();
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/mission/paper_corridor.plan");
        let items = crate::mission::load_mission_file(std::path::Path::new(path)).unwrap();
        let cfg = PlannerConfig::default();
        let home = GeoPoint::DEFAULT_HOME;
        let mut go = |_| ControlFlow::Continue(());
        let full = validate_and_plan(&vehicle, &items, home, &cfg, None, 0, &mut go).unwrap();
        // The corridor leg (to item 5): its start needs a short arm.
        let k = full.plan.legs.iter().position(|l| l.item == 5).unwrap();
        let lp = full.plan.legs[k];
        let arm = full.plan.trajectory.arm(lp.t_start);
        assert!(arm < vehicle.arm.nominal - 0.01, "arm {arm}");
        let from = StartState::hover(lp.from, arm);
        let rest =
            validate_and_plan(&vehicle, &items, home, &cfg, Some(&from), k, &mut go).unwrap();
        assert_eq!(rest.first_leg, k);
        let items_of = |p: &Planned| p.plan.legs.iter().map(|l| l.item).collect::<Vec<_>>();
        assert_eq!(items_of(&rest)[..], items_of(&full)[k..]);
        // It starts at rest at the leg's start point.
        let s0 = replan::state_at(&rest.plan.trajectory, 0.0);
        assert!((s0.pos - lp.from).norm() < 1e-6 && s0.vel.norm() < 1e-9);
        assert!((s0.arm - arm).abs() < 1e-9);
        // Past the last leg there is nothing to plan.
        let n = full.plan.legs.len();
        assert!(validate_and_plan(&vehicle, &items, home, &cfg, Some(&from), n, &mut go).is_err());
    }
}
