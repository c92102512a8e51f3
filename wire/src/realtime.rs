//! Real-time scheduling for the processes that run a control cycle: the
//! SITL (standing in for a flight controller, which has a hard-real-time
//! scheduler of its own) and `morphlink serve` on a companion computer.
//!
//! Under the default Linux scheduler a 250 Hz loop waits behind whatever
//! else holds the cores (builds, logging, other services): a 4 ms cycle is
//! then missed now and then however little work it does. `SCHED_FIFO`
//! runs it as soon as it is ready. It needs `CAP_SYS_NICE` (or root, or an
//! `rtprio` limit), so it is opt-in and a refusal is an error the user sees,
//! not a silent fallback.

use std::fmt;

/// Valid `SCHED_FIFO` priorities on Linux (1 lowest … 99 highest).
pub const PRIORITY_RANGE: std::ops::RangeInclusive<i32> = 1..=99;

/// Why the scheduling class could not be changed.
#[derive(Debug)]
pub enum RealtimeError {
    OutOfRange(i32),
    Refused {
        priority: i32,
        source: std::io::Error,
    },
}

impl fmt::Display for RealtimeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RealtimeError::OutOfRange(p) => write!(
                f,
                "real-time priority {p}: out of range {}..={}",
                PRIORITY_RANGE.start(),
                PRIORITY_RANGE.end()
            ),
            RealtimeError::Refused { priority, source } => write!(
                f,
                "real-time priority {priority}: {source} (SCHED_FIFO needs CAP_SYS_NICE, root \
                 or an rtprio limit; or run without --rt-priority)"
            ),
        }
    }
}

impl std::error::Error for RealtimeError {}

/// Put the calling thread in `SCHED_FIFO` at `priority`. Threads it starts
/// afterwards inherit the class, so call it before starting a runtime.
pub fn set_fifo(priority: i32) -> Result<(), RealtimeError> {
    if !PRIORITY_RANGE.contains(&priority) {
        return Err(RealtimeError::OutOfRange(priority));
    }
    imp::fifo(priority).map_err(|source| RealtimeError::Refused { priority, source })
}

/// Put the calling thread back in the default time-sharing class: for work
/// that must not compete with the control cycle (planning a mission).
pub fn set_normal() {
    // Cannot fail for the calling thread going down in priority; if it
    // somehow did, the thread keeps running, only at the higher priority.
    let _ = imp::normal();
}

#[cfg(target_os = "linux")]
mod imp {
    pub fn fifo(priority: i32) -> std::io::Result<()> {
        set(libc::SCHED_FIFO, priority)
    }

    pub fn normal() -> std::io::Result<()> {
        set(libc::SCHED_OTHER, 0)
    }

    fn set(policy: i32, priority: i32) -> std::io::Result<()> {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: `param` is a valid sched_param for the duration of the
        // call; pid 0 is the calling thread.
        let rc = unsafe { libc::sched_setscheduler(0, policy, &param) };
        if rc == 0 {
            Ok(())
        } else {
            Err(std::io::Error::last_os_error())
        }
    }
}

/// Elsewhere the default scheduler is all there is: asking for SCHED_FIFO
/// is refused, going back to normal has nothing to do.
#[cfg(not(target_os = "linux"))]
mod imp {
    pub fn fifo(_priority: i32) -> std::io::Result<()> {
        Err(std::io::Error::new(
            std::io::ErrorKind::Unsupported,
            "SCHED_FIFO is only supported on Linux here",
        ))
    }

    pub fn normal() -> std::io::Result<()> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn out_of_range_priorities_are_refused_with_the_range() {
        for p in [0, 100, -1] {
            let e = set_fifo(p).unwrap_err();
            assert!(e.to_string().contains("out of range 1..=99"), "{e}");
        }
    }

    #[test]
    fn going_back_to_normal_is_harmless() {
        set_normal();
        #[cfg(target_os = "linux")]
        // SAFETY: plain query of the calling thread's policy.
        assert_eq!(unsafe { libc::sched_getscheduler(0) }, libc::SCHED_OTHER);
    }
}
