//! The user the process runs as: the daemon refuses root unless told, and owns its recording
//! directory; the tests start the daemon with `--allow-root` when they run as root.

/// The effective user id.
pub fn effective_uid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// Whether the process runs as root.
pub fn is_root() -> bool {
    effective_uid() == 0
}
