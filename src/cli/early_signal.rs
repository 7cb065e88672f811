//! SIGHUP from before the first line of `main`.
//!
//! A SIGHUP's default action ends the process, and the service's own handlers
//! (`run::install_handlers`) are installed only once the Rust runtime is up and the arguments
//! are parsed, some milliseconds after exec. A handler installed from the executable's
//! pre-initialisation array (`.preinit_array`, run by the dynamic loader before any shared
//! library's constructor) closes most of that window: it only notes the signal. `run` then
//! installs its real handlers over it; every other subcommand gives SIGHUP back its previous
//! action with [`restore`], which also delivers a SIGHUP that came early. What remains is the
//! dynamic loader mapping and relocating the shared libraries, before any code of this
//! program runs.

use std::sync::atomic::{AtomicBool, Ordering};

/// A SIGHUP arrived before [`restore`].
static SEEN: AtomicBool = AtomicBool::new(false);
/// SIGHUP was ignored when the process started (`nohup`): left alone.
static WAS_IGNORED: AtomicBool = AtomicBool::new(false);

extern "C" fn note(_: libc::c_int) {
    SEEN.store(true, Ordering::SeqCst);
}

extern "C" fn catch_early() {
    // SAFETY: sigaction with a zeroed, then filled struct; the handler only stores an atomic,
    // which is async-signal-safe.
    unsafe {
        let mut old: libc::sigaction = std::mem::zeroed();
        if libc::sigaction(libc::SIGHUP, std::ptr::null(), &mut old) == 0
            && old.sa_sigaction == libc::SIG_IGN
        {
            WAS_IGNORED.store(true, Ordering::SeqCst);
            return;
        }
        let mut action: libc::sigaction = std::mem::zeroed();
        action.sa_sigaction = note as extern "C" fn(libc::c_int) as libc::sighandler_t;
        action.sa_flags = libc::SA_RESTART;
        libc::sigemptyset(&mut action.sa_mask);
        libc::sigaction(libc::SIGHUP, &action, std::ptr::null_mut());
    }
}

/// Run by the dynamic loader before the shared libraries' constructors and before `main`.
#[used]
#[link_section = ".preinit_array"]
static CATCH_EARLY: extern "C" fn() = catch_early;

/// Gives SIGHUP back the action it had at exec (default or ignored) and, when one arrived in
/// the meantime and the default action applies, delivers it now. For every subcommand but
/// `run`.
pub fn restore() {
    if WAS_IGNORED.load(Ordering::SeqCst) {
        return;
    }
    // SAFETY: plain libc calls on a valid signal number.
    unsafe {
        libc::signal(libc::SIGHUP, libc::SIG_DFL);
        if SEEN.load(Ordering::SeqCst) {
            libc::raise(libc::SIGHUP);
        }
    }
}
