//! A second thread for the per-frame loops: [`Helper::join`] runs one closure on the caller's
//! thread and one on a helper thread that lives as long as the [`Helper`], like
//! `rayon::join`, but without allocating. A tracked frame allocates nothing (see
//! `tests/tracking_allocations.rs`), and a thread pool's job queue does allocate now and then
//! when it is fed from outside the pool, as the processing thread feeds it; so this one
//! hand-off slot, a mutex and a condition variable, is written here.
//!
//! A helper that could not be started, or [`Helper::serial`], runs both closures on the
//! caller's thread, one after the other.
//!
//! Waking a sleeping thread can take longer than the work (on a virtual machine whose idle
//! core is halted, hundreds of microseconds): so the helper spins for a short while after each
//! task before it sleeps (the frame loop posts twice in a row), the caller spins briefly
//! before it sleeps, and a caller that finishes its half before the helper has woken takes the
//! posted half back and runs it itself. A join therefore never takes much longer than the two
//! halves run one after the other.

use std::cell::UnsafeCell;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long either side spins before it sleeps.
const SPIN: Duration = Duration::from_micros(50);

/// [`Shared::phase`]: a task is posted.
const POSTED: u8 = 1;
/// [`Shared::phase`]: the posted task finished.
const FINISHED: u8 = 2;
/// [`Shared::phase`]: anything else.
const OTHER: u8 = 0;

/// A closure on the caller's stack, type-erased for the helper thread.
struct Task {
    data: *const (),
    run: unsafe fn(*const ()),
}

// SAFETY: `data` points at a `Job` whose closure and result are `Send`; the helper dereferences
// it only between `Helper::join` posting it and `join` seeing it finished, while `join` keeps
// the job alive on its stack and does not touch it.
unsafe impl Send for Task {}

/// A caught panic's payload.
type Panic = Box<dyn std::any::Any + Send>;

/// The hand-off slot.
enum State {
    /// Nothing to do.
    Idle,
    /// A task for the helper.
    Posted(Task),
    /// The helper is running the task.
    Running,
    /// The helper finished the task (with its panic's payload if it panicked).
    Finished(Option<Panic>),
    /// The helper thread is to end.
    Quit,
}

struct Shared {
    state: Mutex<State>,
    changed: Condvar,
    /// What the state is, for spinning without the lock (the lock's state decides).
    phase: AtomicU8,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        // Nothing runs under the lock that can panic, so a poisoned lock still holds a
        // consistent state.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn wait<'a>(&self, guard: MutexGuard<'a, State>) -> MutexGuard<'a, State> {
        self.changed.wait(guard).unwrap_or_else(|e| e.into_inner())
    }

    /// Spins for up to [`SPIN`] until the phase is `phase`.
    fn spin_until(&self, phase: u8) {
        let start = Instant::now();
        while self.phase.load(Ordering::Acquire) != phase && start.elapsed() < SPIN {
            for _ in 0..64 {
                std::hint::spin_loop();
            }
        }
    }

    fn new() -> Arc<Self> {
        Arc::new(Self {
            state: Mutex::new(State::Idle),
            changed: Condvar::new(),
            phase: AtomicU8::new(OTHER),
        })
    }
}

/// One helper thread for [`Helper::join`] (or none: [`Helper::serial`]).
pub struct Helper {
    /// The hand-off slot and the thread (None: serial, which allocates nothing).
    thread: Option<(Arc<Shared>, JoinHandle<()>)>,
}

impl std::fmt::Debug for Helper {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Helper")
            .field("parallel", &self.is_parallel())
            .finish()
    }
}

impl Default for Helper {
    /// A helper that runs everything on the caller's thread.
    fn default() -> Self {
        Self::serial()
    }
}

impl Clone for Helper {
    /// A helper of the same kind, with its own thread.
    fn clone(&self) -> Self {
        if self.is_parallel() {
            Self::new()
        } else {
            Self::serial()
        }
    }
}

impl Helper {
    /// A helper thread; serial if the thread cannot be started.
    pub fn new() -> Self {
        let shared = Shared::new();
        let theirs = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("skycompass-helper".into())
            .spawn(move || serve(&theirs));
        match thread {
            Ok(t) => Self {
                thread: Some((shared, t)),
            },
            Err(e) => {
                tracing::warn!(error = %e, "no helper thread: the frame loops run on one thread");
                Self::serial()
            }
        }
    }

    /// A helper where the machine has a second core to give it (serial otherwise).
    pub fn for_this_machine() -> Self {
        match std::thread::available_parallelism() {
            Ok(n) if n.get() >= 2 => Self::new(),
            _ => Self::serial(),
        }
    }

    /// No helper thread: [`Helper::join`] runs both closures in turn.
    pub fn serial() -> Self {
        Self { thread: None }
    }

    /// True when [`Helper::join`] runs its second closure on another thread.
    pub fn is_parallel(&self) -> bool {
        self.thread.is_some()
    }

    /// Runs `a` here and `b` on the helper thread, and returns both results once both are
    /// done. A panic in either is resumed here, after both have ended. (`&mut`: one caller at
    /// a time, which the one hand-off slot needs.)
    pub fn join<RA, RB, A, B>(&mut self, a: A, b: B) -> (RA, RB)
    where
        A: FnOnce() -> RA,
        B: FnOnce() -> RB + Send,
        RB: Send,
    {
        let Some((shared, _)) = &self.thread else {
            let ra = a();
            return (ra, b());
        };
        let job = Job {
            f: UnsafeCell::new(Some(b)),
            result: UnsafeCell::new(None),
        };
        let task = Task {
            data: (&job as *const Job<B, RB>).cast(),
            run: run_job::<B, RB>,
        };
        {
            let mut state = shared.lock();
            *state = State::Posted(task);
            shared.phase.store(POSTED, Ordering::Release);
            shared.changed.notify_all();
        }
        // Waits for the helper even if `a` panics: the job lives on this stack.
        let wait = WaitForHelper {
            shared,
            panicked: None,
        };
        let ra = a();
        if let Some(payload) = wait.finish() {
            std::panic::resume_unwind(payload);
        }
        // SAFETY: the job has run to its end, here or on the helper, which is done with it.
        let rb = unsafe { (*job.result.get()).take() };
        match rb {
            Some(rb) => (ra, rb),
            None => unreachable!("a finished job holds its result"),
        }
    }
}

impl Drop for Helper {
    fn drop(&mut self) {
        if let Some((shared, thread)) = self.thread.take() {
            *shared.lock() = State::Quit;
            shared.changed.notify_all();
            let _ = thread.join();
        }
    }
}

/// The closure the helper runs and the slot for its result.
struct Job<B, R> {
    f: UnsafeCell<Option<B>>,
    result: UnsafeCell<Option<R>>,
}

/// Runs the job at `data` once.
///
/// # Safety
/// `data` must point at a live `Job<B, R>` that nothing else accesses until this returns.
unsafe fn run_job<B: FnOnce() -> R, R>(data: *const ()) {
    // SAFETY: the caller's contract.
    let job = unsafe { &*data.cast::<Job<B, R>>() };
    // SAFETY: the helper has the job to itself while it runs (see `Task`).
    let f = unsafe { (*job.f.get()).take() };
    if let Some(f) = f {
        let r = f();
        // SAFETY: as above.
        unsafe { *job.result.get() = Some(r) };
    }
}

/// Waits for the posted task to finish, also while unwinding.
struct WaitForHelper<'a> {
    shared: &'a Shared,
    panicked: Option<Panic>,
}

impl WaitForHelper<'_> {
    /// Waits until the posted task has run: on the helper, or here, taken back from a helper
    /// that has not started it.
    fn wait(&mut self) {
        self.shared.spin_until(FINISHED);
        let mut state = self.shared.lock();
        loop {
            match std::mem::replace(&mut *state, State::Idle) {
                State::Finished(panicked) => {
                    self.shared.phase.store(OTHER, Ordering::Release);
                    self.panicked = panicked;
                    return;
                }
                State::Posted(task) => {
                    self.shared.phase.store(OTHER, Ordering::Release);
                    drop(state);
                    // SAFETY: the task is this caller's own, posted by `join`, never started.
                    let ran = catch_unwind(AssertUnwindSafe(|| unsafe { (task.run)(task.data) }));
                    self.panicked = ran.err();
                    return;
                }
                // Taken back and run already.
                State::Idle => return,
                other => {
                    *state = other;
                    state = self.shared.wait(state);
                }
            }
        }
    }

    /// Waits, and gives the second closure's panic, if it panicked.
    fn finish(mut self) -> Option<Panic> {
        self.wait();
        let panicked = self.panicked.take();
        std::mem::forget(self);
        panicked
    }
}

impl Drop for WaitForHelper<'_> {
    fn drop(&mut self) {
        self.wait();
    }
}

/// The helper thread: runs posted tasks until told to quit.
fn serve(shared: &Shared) {
    loop {
        let task = {
            shared.spin_until(POSTED);
            let mut state = shared.lock();
            loop {
                match std::mem::replace(&mut *state, State::Running) {
                    State::Posted(task) => {
                        shared.phase.store(OTHER, Ordering::Release);
                        break task;
                    }
                    State::Quit => return,
                    other => {
                        *state = other;
                        state = shared.wait(state);
                    }
                }
            }
        };
        // SAFETY: `join` posted the task and waits for `Finished` before its job goes.
        let ran = catch_unwind(AssertUnwindSafe(|| unsafe { (task.run)(task.data) }));
        {
            let mut state = shared.lock();
            *state = State::Finished(ran.err());
            shared.phase.store(FINISHED, Ordering::Release);
        }
        shared.changed.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_halves_run_and_return_their_results_on_two_threads() {
        let mut helper = Helper::new();
        assert!(helper.is_parallel());
        let here = std::thread::current().id();
        // Back to back, as the frame loop joins: whichever thread runs the second half, both
        // results come back.
        let mut on_helper = 0;
        for k in 0..2000u64 {
            let data: Vec<u64> = (0..100).map(|i| i * k).collect();
            let (lo, hi) = data.split_at(50);
            let (a, (b, on)) = helper.join(
                || lo.iter().sum::<u64>(),
                || (hi.iter().sum::<u64>(), std::thread::current().id()),
            );
            assert_eq!(a + b, 4950 * k);
            on_helper += usize::from(on != here);
        }
        println!("{on_helper} of 2000 second halves ran on the helper");
        // A first half that takes a while leaves the second to the helper.
        let (_, on) = helper.join(
            || std::thread::sleep(Duration::from_millis(20)),
            || std::thread::current().id(),
        );
        assert_ne!(on, here, "the second half ran on the helper");
        let mut serial = Helper::serial();
        let (a, on) = serial.join(|| 1, || std::thread::current().id());
        assert_eq!((a, on), (1, here));
    }

    #[test]
    fn a_panic_on_either_side_reaches_the_caller_and_the_helper_keeps_working() {
        let mut helper = Helper::new();
        let mut out = [0u8; 2];
        let (x, y) = out.split_at_mut(1);
        let r = catch_unwind(AssertUnwindSafe(|| {
            helper.join(|| x[0] = 1, || panic!("second half"))
        }));
        let payload = r.expect_err("the second half's panic");
        assert_eq!(payload.downcast_ref::<&str>(), Some(&"second half"));
        assert_eq!(x[0], 1, "the first half ran to its end");
        let r = catch_unwind(AssertUnwindSafe(|| {
            helper.join(|| panic!("first half"), || y[0] = 2)
        }));
        assert!(r.is_err());
        assert_eq!(
            y[0], 2,
            "the helper's half finished before the panic went on"
        );
        assert_eq!(helper.join(|| 3, || 4), (3, 4));
    }

    #[test]
    fn a_cloned_helper_has_a_thread_of_its_own_and_dropping_ends_it() {
        let mut a = Helper::new();
        let mut b = a.clone();
        let ids = |h: &mut Helper| {
            h.join(
                || std::thread::sleep(Duration::from_millis(20)),
                || std::thread::current().id(),
            )
            .1
        };
        assert_ne!(ids(&mut a), ids(&mut b));
        drop(a);
        assert_eq!(b.join(|| 5, || 6), (5, 6));
        assert!(!Helper::serial().clone().is_parallel());
    }
}
