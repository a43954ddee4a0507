//! A team of helper threads that spin for the length of one pass and take each op's bands as
//! soon as they are published.
//!
//! Why not rayon here: between two of a forward pass's 54 ops an idle rayon worker yields and
//! then sleeps, and on a machine whose other core runs anything at all (even nice-19 builds)
//! a yielding worker gets the core back only at a scheduler tick. Measured on a 2-core AVX2
//! EPYC with other sessions compiling: every op took as long on 2 threads as on 1. The helpers
//! spin only while a pass runs (a few milliseconds) and park in between.

use std::cell::{Cell, UnsafeCell};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

/// A job: called once per member with the member's index (0 is the caller).
type Job = *const (dyn Fn(usize) + Sync + 'static);

struct Shared {
    /// A pass runs: helpers spin instead of parking.
    active: AtomicBool,
    /// Bumped once per published job.
    generation: AtomicUsize,
    /// Helpers done with the current job.
    done: AtomicUsize,
    /// A helper's job panicked.
    panicked: AtomicBool,
    /// The current job; valid from its generation's bump until `done` counts every helper.
    job: UnsafeCell<Job>,
}

// SAFETY: `job` is written only by the member holding `Team::busy`, before the release-store of
// `generation` that the helpers acquire, and read only by helpers between that and `done`; the
// job it points to is `Sync`.
unsafe impl Sync for Shared {}
unsafe impl Send for Shared {}

struct Team {
    shared: Arc<Shared>,
    helpers: Vec<std::thread::Thread>,
    /// Held by the one pass the team works for.
    busy: Mutex<()>,
}

thread_local! {
    /// Set on the thread running a pass with the team.
    static LEADER: Cell<bool> = const { Cell::new(false) };
}

fn team() -> &'static Team {
    static TEAM: OnceLock<Team> = OnceLock::new();
    TEAM.get_or_init(|| {
        let shared = Arc::new(Shared {
            active: AtomicBool::new(false),
            generation: AtomicUsize::new(0),
            done: AtomicUsize::new(0),
            panicked: AtomicBool::new(false),
            job: UnsafeCell::new(std::ptr::null::<fn(usize)>() as Job),
        });
        let n = super::super::engine::thread_count().saturating_sub(1);
        let helpers = (1..=n)
            .map(|member| {
                let shared = shared.clone();
                std::thread::Builder::new()
                    .name(format!("facesolve-native-team-{member}"))
                    .spawn(move || helper(&shared, member))
                    .expect("spawning a native engine team thread")
                    .thread()
                    .clone()
            })
            .collect();
        Team {
            shared,
            helpers,
            busy: Mutex::new(()),
        }
    })
}

fn helper(shared: &Shared, member: usize) {
    let mut seen = 0;
    loop {
        let generation = shared.generation.load(Ordering::Acquire);
        if generation != seen {
            seen = generation;
            // SAFETY: published before the generation bump; the leader keeps it alive until
            // `done` counts this helper.
            let job = unsafe { *shared.job.get() };
            let run = std::panic::AssertUnwindSafe(|| unsafe { (*job)(member) });
            if std::panic::catch_unwind(run).is_err() {
                shared.panicked.store(true, Ordering::Release);
            }
            shared.done.fetch_add(1, Ordering::AcqRel);
        } else if shared.active.load(Ordering::Acquire) {
            std::hint::spin_loop();
        } else {
            // Unparked when a pass starts; spurious wake-ups loop back here.
            std::thread::park();
        }
    }
}

/// Runs `f` with the team working for it (see [`run`]); if the team has no helpers or works
/// for another pass, `f` runs without it.
pub(crate) fn lead<R>(f: impl FnOnce() -> R) -> R {
    let t = team();
    if t.helpers.is_empty() || LEADER.with(|l| l.get()) {
        return f();
    }
    let Ok(_busy) = t.busy.try_lock() else {
        return f();
    };
    struct End<'a>(&'a Team);
    impl Drop for End<'_> {
        fn drop(&mut self) {
            self.0.shared.active.store(false, Ordering::Release);
            LEADER.with(|l| l.set(false));
        }
    }
    t.shared.active.store(true, Ordering::Release);
    for h in &t.helpers {
        h.unpark();
    }
    LEADER.with(|l| l.set(true));
    let _end = End(t);
    f()
}

/// Members of the team the calling thread leads (1 if it leads none).
pub(crate) fn members() -> usize {
    if LEADER.with(|l| l.get()) {
        team().helpers.len() + 1
    } else {
        1
    }
}

/// Calls `job(member)` on every member of the team the calling thread leads (itself as member
/// 0) and returns when all are done. Only call it where [`members`] > 1.
pub(crate) fn run(job: &(dyn Fn(usize) + Sync)) {
    let t = team();
    debug_assert!(LEADER.with(|l| l.get()));
    let s = &t.shared;
    // SAFETY: the lifetime is erased only for the helpers, and `Wait` below keeps this frame
    // (and so `job`) alive until every helper has finished with it, even if member 0 panics.
    let erased: Job =
        unsafe { std::mem::transmute::<*const (dyn Fn(usize) + Sync + '_), Job>(job) };
    s.done.store(0, Ordering::Relaxed);
    // SAFETY: only the leader writes the job, and no helper reads it before the bump below.
    unsafe { *s.job.get() = erased };
    s.generation.fetch_add(1, Ordering::AcqRel);
    struct Wait<'a>(&'a Shared, usize);
    impl Drop for Wait<'_> {
        fn drop(&mut self) {
            while self.0.done.load(Ordering::Acquire) < self.1 {
                std::hint::spin_loop();
            }
        }
    }
    let wait = Wait(s, t.helpers.len());
    job(0);
    drop(wait);
    if s.panicked.swap(false, Ordering::AcqRel) {
        panic!("a native engine team thread panicked");
    }
}
