//! Real-time set-up of the control thread (DESIGN.md §5): SCHED_FIFO at a priority, pinned
//! to a CPU, memory locked and the stack pre-faulted; absolute-deadline sleeps on
//! CLOCK_MONOTONIC.

use std::time::{Duration, Instant};

/// The CPU numbers a thread can be pinned to are below this (the kernel's `cpu_set_t`).
pub const CPU_LIMIT: usize = libc::CPU_SETSIZE as usize;

/// What the set-up achieved; each failure is said once, by the caller, with its reason.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RealtimeReport {
    /// SCHED_FIFO could not be set: why.
    pub scheduler: Option<String>,
    /// The CPU affinity could not be set: why.
    pub affinity: Option<String>,
    /// mlockall failed: why.
    pub memory_lock: Option<String>,
}

impl RealtimeReport {
    /// Everything asked for was granted.
    pub fn is_complete(&self) -> bool {
        self.scheduler.is_none() && self.affinity.is_none() && self.memory_lock.is_none()
    }

    /// The failures, one per line.
    pub fn problems(&self) -> Vec<String> {
        [("SCHED_FIFO", &self.scheduler), ("CPU affinity", &self.affinity), ("mlockall", &self.memory_lock)]
            .into_iter()
            .filter_map(|(what, why)| why.as_ref().map(|w| format!("{what}: {w}")))
            .collect()
    }
}

fn last_os_error() -> String {
    std::io::Error::last_os_error().to_string()
}

/// Makes the calling thread a real-time thread as far as the process is allowed.
pub fn make_current_thread_realtime(priority: i32, cpu: Option<usize>, lock_memory: bool) -> RealtimeReport {
    let mut report = RealtimeReport::default();
    if lock_memory {
        // SAFETY: mlockall has no memory-safety preconditions.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
            report.memory_lock = Some(last_os_error());
        }
        prefault_stack();
    }
    if let Some(cpu) = cpu.filter(|&cpu| cpu >= CPU_LIMIT) {
        report.affinity = Some(format!("CPU {cpu}: CPU numbers are below {CPU_LIMIT}"));
    } else if let Some(cpu) = cpu {
        // SAFETY: the cpu_set_t is zero-initialised and only touched through the libc macros.
        let result = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, size_of::<libc::cpu_set_t>(), &set)
        };
        if result != 0 {
            report.affinity = Some(format!("CPU {cpu}: {}", last_os_error()));
        }
    }
    let param = libc::sched_param { sched_priority: priority };
    // SAFETY: a valid sched_param for the calling thread.
    if unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) } != 0 {
        report.scheduler = Some(format!("priority {priority}: {}", std::io::Error::last_os_error()));
    }
    report
}

/// The highest-numbered CPU the calling thread may run on (`None` if the kernel does not say).
pub fn last_allowed_cpu() -> Option<usize> {
    // SAFETY: the cpu_set_t is zero-initialised and only touched through the libc macros.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return None;
        }
        (0..CPU_LIMIT).rev().find(|&cpu| libc::CPU_ISSET(cpu, &set))
    }
}

/// Touches 256 KiB of stack so the cycle never page-faults on it.
fn prefault_stack() {
    let mut buffer = [0u8; 256 * 1024];
    for i in (0..buffer.len()).step_by(4096) {
        // SAFETY: in-bounds volatile write to a local buffer.
        unsafe { std::ptr::write_volatile(&mut buffer[i], 1) };
    }
    std::hint::black_box(&buffer);
}

/// Sleeps until `deadline` with `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`; `Instant`
/// is CLOCK_MONOTONIC on Linux, so the two agree.
pub fn sleep_until(deadline: Instant) {
    let now = Instant::now();
    if deadline <= now {
        return;
    }
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: ts is a valid out-pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    let target = Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32) + (deadline - now);
    let abs =
        libc::timespec { tv_sec: target.as_secs() as libc::time_t, tv_nsec: target.subsec_nanos() as libc::c_long };
    // EINTR: a signal woke us early; sleep again until the deadline.
    // SAFETY: abs is a valid timespec; the remaining-time pointer may be null with TIMER_ABSTIME.
    while unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &abs, std::ptr::null_mut()) }
        == libc::EINTR
    {}
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sleep_until_does_not_return_early() {
        for micros in [0u64, 50, 500, 2000] {
            let deadline = Instant::now() + Duration::from_micros(micros);
            sleep_until(deadline);
            assert!(Instant::now() >= deadline);
        }
    }

    #[test]
    fn the_last_allowed_cpu_is_one_this_thread_may_run_on() {
        let cpu = last_allowed_cpu().expect("the kernel reports the affinity");
        // On a thread of its own, which ends with its affinity.
        let pinned = std::thread::spawn(move || {
            let report = make_current_thread_realtime(1, Some(cpu), false);
            // SAFETY: sched_getcpu has no preconditions.
            (report.affinity, unsafe { libc::sched_getcpu() })
        });
        assert_eq!(pinned.join().unwrap(), (None, cpu as i32));
    }

    #[test]
    fn a_cpu_past_the_kernels_cpu_set_is_reported_not_pinned() {
        let report = std::thread::spawn(|| make_current_thread_realtime(1, Some(CPU_LIMIT), false)).join().unwrap();
        assert_eq!(report.affinity, Some(format!("CPU {CPU_LIMIT}: CPU numbers are below {CPU_LIMIT}")));
    }

    #[test]
    fn report_lists_what_failed() {
        let report = RealtimeReport { scheduler: Some("Operation not permitted".into()), ..Default::default() };
        assert!(!report.is_complete());
        assert_eq!(report.problems(), ["SCHED_FIFO: Operation not permitted"]);
    }
}
