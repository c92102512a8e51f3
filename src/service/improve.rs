//! The timing of a held plan, improved after its upload was answered.
//!
//! An upload from hover is answered (MISSION_ACK) as soon as the first
//! timing that keeps every limit is planned: a few QP solves, well inside
//! every ground station's wait for that ACK (2.5 s MAVSDK, 1.5 s QGC:
//! docs/serve.md). The full automatic timing of the same legs then runs
//! off the control path. Its plan replaces the held one, and a mission
//! start made meanwhile waits at the start point for it, so the plan flown
//! is always the full timing's, however fast the machine planned — unless
//! the wait outlasts [`IMPROVE_WAIT_MAX`]: then the first plan is flown
//! rather than hover on. If the improvement fails, the first plan
//! (verified like any other) is kept.

use mavlink::dialects::common::MavSeverity;
use std::time::Duration;

use super::missions::{PlanJob, PlanResult, PlanStart, Planned};
use super::*;
use std::sync::atomic::{AtomicBool, Ordering};

/// A plan whose timing is being improved off the control path (held:
/// here; flown: `refine`), and the flag that stops that planning at its
/// next trial.
#[derive(Debug)]
pub struct Retiming {
    pub of: Arc<Planned>,
    cancel: Arc<AtomicBool>,
}

impl Retiming {
    /// The re-timing of `of`, and the flag its planning job watches.
    pub fn start(of: Arc<Planned>) -> (Retiming, Arc<AtomicBool>) {
        let cancel = Arc::new(AtomicBool::new(false));
        (
            Retiming {
                of,
                cancel: cancel.clone(),
            },
            cancel,
        )
    }

    /// Stop its planning at the next trial.
    pub fn stop(&self) {
        self.cancel.store(true, Ordering::Relaxed);
    }
}

/// Longest wait at the start point for an improvement, wall time: past it
/// the first timing (verified like any plan) is flown rather than hover on
/// (a 100-leg improvement takes ~7 s quiet, ~25 s on a loaded 2-core
/// machine).
pub const IMPROVE_WAIT_MAX: Duration = Duration::from_secs(90);

impl Core {
    /// At the start point without the plan to fly: said once; a wait for an
    /// improvement ends after [`IMPROVE_WAIT_MAX`] with the first timing.
    pub(super) fn wait_for_plan(&mut self) {
        let now = self.clock;
        let Some(s) = self.starting.as_mut() else {
            return;
        };
        let Some(since) = s.waiting_since else {
            s.waiting_since = Some(now);
            let what = if s.awaits.is_some() {
                "its improved timing"
            } else {
                "its plan"
            };
            let text = format!("Mission: at the start point, waiting for {what}");
            self.text(MavSeverity::MAV_SEVERITY_INFO, &text);
            return;
        };
        if now.saturating_sub(since) < IMPROVE_WAIT_MAX {
            return;
        }
        if let Some(first) = s.awaits.take() {
            let text = format!(
                "Mission: no improved timing after {} s, flying the first ({:.1} s)",
                IMPROVE_WAIT_MAX.as_secs(),
                first.plan.duration()
            );
            s.plan = Some(first);
            self.text(MavSeverity::MAV_SEVERITY_WARNING, &text);
        }
    }

    /// The held plan is replaced (or cleared): its improvement, if one is
    /// running, is stopped at its next trial (on a 2-core companion it
    /// would hold a core for seconds), unless a start waits for it.
    pub(super) fn drop_improvement(&mut self) {
        let Some(i) = self.improving.take() else {
            return;
        };
        let awaited = self
            .starting
            .as_ref()
            .and_then(|s| s.awaits.as_ref())
            .is_some_and(|a| Arc::ptr_eq(a, &i.of));
        if !awaited {
            i.stop();
        }
    }

    /// Improve the timing of `held`, just answered with its first one.
    pub(super) fn improve(&mut self, held: Arc<Planned>) {
        let (retiming, cancel) = Retiming::start(held.clone());
        let job = PlanJob {
            items: held.mission.items.clone(),
            start: PlanStart::Improve {
                of: held.clone(),
                cancel,
            },
            attempt: 0,
            first: false,
        };
        let (home, cfg) = (held.mission.home, held.cfg.clone());
        self.improving = Some(retiming);
        self.out.push(Effect::Plan(PlanRequest { job, home, cfg }));
    }

    /// The improvement of `of` is in: it replaces `of` where `of` is still
    /// held or awaited; on failure a start waiting for it flies `of`.
    pub(super) fn on_improved(&mut self, of: &Arc<Planned>, res: PlanResult) {
        if self
            .improving
            .as_ref()
            .is_some_and(|i| Arc::ptr_eq(&i.of, of))
        {
            self.improving = None;
        }
        let held = self.planned.as_ref().is_some_and(|h| Arc::ptr_eq(h, of));
        let waiting = self
            .starting
            .as_mut()
            .filter(|s| s.plan.is_none() && s.awaits.as_ref().is_some_and(|b| Arc::ptr_eq(b, of)));
        let wanted = held || waiting.is_some();
        let text = match res {
            Ok(p) => {
                if let Some(s) = waiting {
                    s.plan = Some(p.clone());
                }
                if held {
                    self.planned = Some(p.clone());
                }
                (
                    MavSeverity::MAV_SEVERITY_INFO,
                    format!("Timing improved: {}", summary(&p)),
                )
            }
            Err((_, reason)) => {
                if let Some(s) = waiting {
                    s.plan = Some(of.clone());
                }
                (
                    MavSeverity::MAV_SEVERITY_WARNING,
                    format!(
                        "Timing not improved, {:.1} s kept: {reason}",
                        of.plan.duration()
                    ),
                )
            }
        };
        if wanted {
            self.text(text.0, &text.1);
        } else {
            tracing::info!("improved timing no longer wanted ({})", text.1);
        }
    }
}

/// The plan summary every ground station gets (tests and scripts parse it).
pub(super) fn summary(p: &Planned) -> String {
    format!(
        "legs {}, {:.1} s, min arm {:.3} m, planned in {:.0} ms",
        p.plan.legs.len(),
        p.plan.duration(),
        p.plan.report.arm_range.0,
        p.plan.stats.plan_time_ms
    )
}
