//! The timing of a held plan, improved after its upload was answered.
//!
//! An upload from hover is answered (MISSION_ACK) as soon as the first
//! timing that keeps every limit is planned: a few QP solves, well inside
//! every ground station's wait for that ACK (2.5 s MAVSDK, 1.5 s QGC:
//! docs/serve.md). The full automatic timing of the same legs then runs
//! off the control path. Its plan replaces the held one, and a mission
//! start made meanwhile waits at the start point for it, so the plan flown
//! is always the full timing's, however fast the machine planned. If the
//! improvement fails, the first plan (verified like any other) is kept.

use mavlink::dialects::common::MavSeverity;

use super::missions::{PlanJob, PlanResult, PlanStart, Planned};
use super::*;

impl Core {
    /// Improve the timing of `held`, just answered with its first one.
    pub(super) fn improve(&mut self, held: Arc<Planned>) {
        let job = PlanJob {
            items: held.mission.items.clone(),
            start: PlanStart::Improve { of: held.clone() },
            attempt: 0,
            first: false,
        };
        let (home, cfg) = (held.mission.home, held.cfg.clone());
        self.improving = Some(held);
        self.out.push(Effect::Plan(PlanRequest { job, home, cfg }));
    }

    /// The improvement of `of` is in: it replaces `of` where `of` is still
    /// held or awaited; on failure a start waiting for it flies `of`.
    pub(super) fn on_improved(&mut self, of: &Arc<Planned>, res: PlanResult) {
        if self.improving.as_ref().is_some_and(|b| Arc::ptr_eq(b, of)) {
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
