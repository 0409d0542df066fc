//! Thread priorities for the tools' own threads.

/// Puts the calling thread in `SCHED_IDLE`: any other runnable thread on its cores goes first,
/// and it never preempts one. Threads it starts later inherit it.
pub fn set_calling_thread_sched_idle() -> std::io::Result<()> {
    // SAFETY: sched_param is plain data; pid 0 is the calling thread.
    let param: libc::sched_param = unsafe { std::mem::zeroed() };
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}
