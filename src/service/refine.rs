//! The rest of a mission taken over in flight, re-timed while it is flown.
//!
//! An upload in flight is planned with the first timing that keeps every
//! limit (a few QP solves), so it takes over a few control periods after
//! its last item instead of half a second later (`replan::margin`). The
//! full automatic timing of the legs it has left is then planned off the
//! control path, from the first leg start far enough ahead for that plan
//! to be made in time (`replan::refine_lead`), and spliced in there: the
//! state at a leg start is a waypoint passed at the first plan's speed, so
//! the seam is continuous (position to jerk, arm) and every leg stays
//! whole (a corridor is never entered half-way by a new plan).
//!
//! What is refined is only a faster way to fly the same accepted mission:
//! a refinement that fails, comes too late or is no shorter leaves the
//! first plan, verified like any other, flying.

use mavlink::dialects::common::MavSeverity;

use super::improve::summary;
use super::improve::Retiming;
use super::missions::{PlanJob, PlanResult, PlanStart, Planned};
use super::*;
use crate::planner::Plan;

impl Core {
    /// The leg of `p` (taking over at reference time `at`) from which its
    /// rest can be re-timed: the first leg after the first that starts at
    /// least [`replan::refine_lead`] ahead, with a duration left open.
    pub(super) fn refine_leg(&self, p: &Planned, at: f64) -> Option<usize> {
        let r = self.reference.as_ref()?;
        // Now in `p`'s time (t = 0 at its take-over).
        let now = self.ref_time(r) - at;
        let ahead = now + replan::refine_lead(self.plan_wall_s, self.fc_rate);
        (1..p.plan.legs.len()).find(|&k| {
            p.plan.legs[k].t_start >= ahead
                && p.mission.legs[k..].iter().any(|l| l.duration.is_none())
        })
    }

    /// Re-time the rest of `of` (flown, in the reference's time) from its
    /// leg `leg` on.
    pub(super) fn refine(&mut self, of: Arc<Planned>, leg: usize, attempt: u32) {
        let Some(r) = self.reference.as_ref() else {
            return;
        };
        let at = of.plan.legs[leg].t_start;
        let traj = r.traj.clone();
        let (retiming, cancel) = Retiming::start(of.clone());
        let job = PlanJob {
            items: of.mission.items.clone(),
            start: PlanStart::Refine {
                of: of.clone(),
                state: replan::state_at(&traj, at),
                traj,
                at,
                leg,
                cancel,
            },
            attempt,
            first: false,
        };
        let (home, cfg) = (of.mission.home, of.cfg.clone());
        self.drop_refinement();
        self.refining = Some(retiming);
        self.out.push(Effect::Plan(PlanRequest { job, home, cfg }));
    }

    /// The plan flown changes (a new upload takes over, the mission is
    /// left): a refinement of the old one is stopped at its next trial.
    pub(super) fn drop_refinement(&mut self) {
        if let Some(r) = self.refining.take() {
            r.stop();
        }
    }

    /// The re-timed rest of a plan is in: spliced in at its leg's start if
    /// that plan is still flown, the start still ahead and the rest
    /// shorter; otherwise the first plan flies on.
    pub(super) fn on_refined(&mut self, job: PlanJob, res: PlanResult) {
        let PlanStart::Refine {
            of, traj, at, leg, ..
        } = &job.start
        else {
            return;
        };
        if self
            .refining
            .as_ref()
            .is_some_and(|r| Arc::ptr_eq(&r.of, of))
        {
            self.refining = None;
        }
        let flown = self.mode == FlightMode::Mission
            && self.active.as_ref().is_some_and(|a| Arc::ptr_eq(a, of));
        let tau = match &self.reference {
            Some(r) if flown && Arc::ptr_eq(&r.traj, traj) => self.ref_time(r),
            _ => {
                tracing::info!("re-timed rest no longer wanted: another plan is flown");
                return;
            }
        };
        let p = match res {
            Ok(p) => p,
            Err((_, reason)) => {
                let text = format!("Timing not improved, the first kept: {reason}");
                self.text(MavSeverity::MAV_SEVERITY_WARNING, &text);
                return;
            }
        };
        if tau >= *at {
            // Planned slower than expected (the lead grows with the
            // measured time): from a later leg, if one is left.
            let next = self.refine_leg(of, 0.0).filter(|&k| k > *leg);
            match next {
                Some(k) if job.attempt + 1 < replan::MAX_ATTEMPTS => {
                    tracing::info!("re-timed rest too late for leg {leg}, from leg {k}");
                    self.refine(of.clone(), k, job.attempt + 1);
                }
                _ => self.text(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "Timing not improved in time, the first flies on",
                ),
            }
            return;
        }
        let first_rest = of.plan.trajectory.end_time() - at;
        if p.plan.trajectory.end_time() >= first_rest - 1e-3 {
            let text = format!("Timing kept: the first is as short ({first_rest:.1} s left)");
            self.text(MavSeverity::MAV_SEVERITY_INFO, &text);
            return;
        }
        let text = format!(
            "Timing improved: {} (the rest, {:.1} s before)",
            summary(&p),
            first_rest
        );
        let merged = Arc::new(merged(of, *leg, *at, &p));
        self.splice_in(&merged, *at);
        self.active = Some(merged);
        self.text(MavSeverity::MAV_SEVERITY_INFO, &text);
    }
}

/// `of`'s legs before `leg` (shifted to `rest`'s time, t = 0 at `at`), then
/// `rest`'s: the mission's progress goes on leg by leg across the seam.
fn merged(of: &Planned, leg: usize, at: f64, rest: &Planned) -> Planned {
    let mut legs: Vec<_> = of.plan.legs[..leg]
        .iter()
        .map(|l| crate::planner::LegPlan {
            t_start: l.t_start - at,
            t_end: l.t_end - at,
            ..*l
        })
        .collect();
    legs.extend(rest.plan.legs.iter().copied());
    Planned {
        mission: of.mission.clone(),
        plan: Plan {
            legs,
            ..rest.plan.clone()
        },
        first_leg: of.first_leg,
        cfg: of.cfg.clone(),
    }
}
